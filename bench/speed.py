"""Speed of the controllers, measured side by side in one run on this machine.

    python -m bench.speed [--out DIR] [--quick]

1. per subsystem: the fast solver (Gauss-Newton SQP + DAQP, compiled C) against IPOPT on
   the same problems, captured from the in-process coop DMPC loop on the helix; IPOPT both
   with its functions interpreted (CasADi SX) and compiled to C, so the ratio is given
   both ways;
2. a DMPC step in one process (``agents.loop.run_dmpc``) against a step across processes
   over Zenoh (``launch.py``, ``summary.json`` ``step_latency_ms``);
3. a DMPC step against a centralised MPC step (``CentralisedMPC.solve``, all five inputs)
   on the same states, beside the paper's Table 2;
4. the Zenoh hops of the launch run (``latency_ms.plan_hop``, ``latency_ms.state_hop``);
5. step cost against the horizon N (in-process, interpreted CasADi, ``jit=False``);
6. tracking error and step latency against the exchange rounds K (``launch.py --rounds K
   --round-tol 0``: every round, every step);
7. where the CPU goes: each process's CPU per step in those launch runs (sampled from
   /proc); deliveries and CPU per step of rounds that stop when the plans agree
   (``--round-tol``) beside every round (pairs of runs back to back, the order
   alternating), and a step's phases from each run's recording;
   what one Zenoh message costs its publisher, the router and a subscriber
   (``bench.cpu``): on a machine with few cores this, not the solvers, bounds the step;
8. the floor (``bench.floor``): a step's message pattern between real processes over
   Zenoh with none of the work (each agent spinning part 1's solve time instead), against
   which the launch run's step latency is read.

Prints one Markdown table (the machine at its top), writes it with all figures to
``DIR/speed.json`` and plots ``DIR/solvers.png``, ``DIR/horizon.png``, ``DIR/rounds.png``.
Progress goes to stderr, one line per phase. On this 2-core machine the full run takes
about 7 min (nine 60 s lockstep runs) and ``--quick`` (shorter phases) about 1.5 min,
once the compiled code is cached (~2 min more the first time: five subsystems and the
centralised problem, for the fast solver and for IPOPT).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from unittest import mock

import casadi as ca
import numpy as np

from agents import loop
from agents.core import (
    SUBSYSTEM_NAMES,
    SUBSYSTEMS,
    CentralisedMPC,
    RefWindow,
    SubsystemAgent,
    shift_plan,
    wrap_heading_reference,
)
from analysis.results import cpu_model, package_version
from analysis.summary import percentiles
from bench import floor
from bench.cpu import CpuSampler, cpu_per_step, describe_reference, message_cost, speed_reference
from bench.record import stamp
from common.bus.keys import kind_of
from common.control.settings import MPCSettings
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.recording.mcap_io import read_messages
from common.reference.path import HelixPath
from common.reference.run import RunReference, build_run_reference, default_cache_dir
from plant.core import PlantError, PlantSimulator

ROOT = Path(__file__).resolve().parents[1]
#: Wei et al. (2023), Table 2: computation time per step of DMPC and CMPC, ms
PAPER_DMPC_MS = 34.8
PAPER_CMPC_MS = 372.9
#: the horizon the ratios of the horizon sweep refer to (the project's default)
DEFAULT_HORIZON = MPCSettings().horizon


@dataclass(frozen=True)
class BenchConfig:
    """How much of each phase to run."""

    collect_s: float = (
        15.0  #: simulated s of the in-process DMPC run that supplies problems and states
    )
    problems: int = 100  #: problems per subsystem timed with each solver
    #: simulated s of the launch.py run (parts 2 and 4): 60, as long as part 6's runs (then
    #: its K = 3 run is part 2's) and long enough that the helix's start, where the plans
    #: change most, does not dominate part 7's rounds that stop early
    launch_s: float = 60.0
    horizons: tuple = (1, 2, 3, 6, 10, 15, 20, 30)  #: N of the horizon sweep
    horizon_s: float = 5.0  #: simulated s per N
    rounds: tuple = (1, 2, 3, 5)  #: K of the rounds sweep
    rounds_s: float = 60.0  #: simulated s per K (launch.py runs)
    jit: bool = True  #: compiled fast solver (False: interpreted CasADi, for tests)
    launch_timeout_s: float = 900.0  #: a launch.py run that takes longer is stopped
    messages: int = 2000  #: messages of the Zenoh per-message CPU measurement (part 7)
    #: part 7's rounds that stop when the plans agree, beside every round (--round-tol)
    round_tol: float = 0.01
    #: subsystems whose problems IPOPT also solves with its functions compiled to C
    #: (part 1; each compiles once, seconds, then cached), and whether CMPC too (part 3)
    ipopt_compiled: tuple = tuple(SUBSYSTEM_NAMES)
    cmpc_ipopt_compiled: bool = True
    floor_steps: int = 600  #: steps of each row of the floor (part 8)
    #: pairs of runs, every round against early stop, back to back (part 7)
    stop_pairs: int = 2


FULL = BenchConfig()
QUICK = BenchConfig(
    collect_s=5.0,
    problems=20,
    launch_s=12.0,
    horizons=(1, 3, 6, 10),
    horizon_s=2.0,
    rounds=(1, MPCSettings().rounds),  # one round and the default (part 7's every round)
    rounds_s=12.0,
    messages=500,
    ipopt_compiled=(SUBSYSTEM_NAMES[0],),
    cmpc_ipopt_compiled=False,
    floor_steps=100,
    stop_pairs=1,
)
#: every part once, as short as it can be and still hold each part's structure: the test
#: suite's case of this benchmark (its figures are not the benchmark's); 3 s launch runs
#: (the default exchange still stops early in some of their 30 steps), two short horizons,
#: 10 steps a floor row after its warm-up
SMOKE = replace(
    QUICK,
    collect_s=2.0,
    problems=4,
    launch_s=3.0,
    horizons=(1, 2),
    horizon_s=0.5,
    rounds_s=3.0,
    messages=50,
    floor_steps=floor.WARMUP_STEPS + 10,
)


def progress(text: str) -> None:
    """One progress line on stderr."""
    print(f"[bench.speed] {text}", file=sys.stderr, flush=True)


# -- machine --------------------------------------------------------------------------------


def machine_info() -> dict:
    """CPU, cores and the versions that matter for the figures."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "python": platform.python_version(),
        "casadi": ca.__version__,
        "numpy": np.__version__,
        "daqp": package_version("daqp"),
        "eclipse-zenoh": package_version("eclipse-zenoh"),
        "platform": platform.platform(),
        "load_1min_start": load_average(),
    }


def load_average() -> float | None:
    """The 1-minute load average (other work on the machine skews every figure)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


# -- an instrumented in-process DMPC run ----------------------------------------------------


@dataclass
class Solve:
    """One call of a subsystem's solver inside the loop."""

    step: int
    z0: np.ndarray  #: warm start (the agent's previous plan)
    p: np.ndarray  #: parameters: ProblemBuilder.pack(x0, U assumed (N, 5), RefWindow)
    solve_ms: float
    status: str
    iterations: int


@dataclass
class Trace:
    """What an instrumented ``run_dmpc`` saw."""

    plant_calls: list = field(default_factory=list)  #: (start, end) perf_counter of each plant step
    states: list = field(
        default_factory=list
    )  #: x_k, the state the controllers solved from at step k
    solves: dict = field(default_factory=lambda: {n: [] for n in SUBSYSTEM_NAMES})
    agents: dict = field(default_factory=dict)
    error: str | None = None  #: the PlantError that ended the run early, if any

    @property
    def steps(self) -> int:
        """Completed steps."""
        return len(self.plant_calls)


class RecordingSolver:
    """Forwards ``solve`` to a subsystem's solver and records the problem and its time.

    Recording costs a few microseconds per call (two array copies), against steps of
    several milliseconds."""

    def __init__(self, inner, trace: Trace, name: str):
        self.inner = inner
        self.trace = trace
        self.name = name

    def solve(self, z0, p):
        res = self.inner.solve(z0, p)
        self.trace.solves[self.name].append(
            Solve(
                self.trace.steps,
                np.array(z0, dtype=float),
                np.array(p, dtype=float),
                res.solve_ms,
                res.status,
                res.iterations,
            )
        )
        return res


class StampedPlant(PlantSimulator):
    """The plant of ``run_dmpc``, stamping each step (the controllers of step k run between
    the end of plant step k-1 and the start of plant step k)."""

    def __init__(self, trace: Trace, *args, **kw):
        super().__init__(*args, **kw)
        self.trace = trace

    def step(self, u5, t):
        x = self.x.copy()
        t0 = time.perf_counter()
        out = super().step(u5, t)
        self.trace.plant_calls.append((t0, time.perf_counter()))
        self.trace.states.append(x)
        return out


def instrumented_run(params: RobotParams, settings: MPCSettings, ref: RunReference) -> Trace:
    """Run the real ``agents.loop.run_dmpc`` with its agents' solvers recorded and its plant
    stamped (both swapped in for the call only). A run that leaves the model's domain
    ends early with ``trace.error`` set; what ran until then is kept."""
    trace = Trace()

    def make_agent(name, p, s):
        agent = SubsystemAgent(name, p, s)
        agent.solver = RecordingSolver(agent.solver, trace, name)
        trace.agents[name] = agent
        return agent

    def make_plant(*args, **kw):
        return StampedPlant(trace, *args, **kw)

    with (
        mock.patch.object(loop, "SubsystemAgent", make_agent),
        mock.patch.object(loop, "PlantSimulator", make_plant),
    ):
        try:
            loop.run_dmpc(params, settings, ref)
        except PlantError as e:
            trace.error = str(e)
    return trace


def step_times(trace: Trace) -> dict:
    """Per-step times (ms) of every step but the first; step 0 is left out because it also holds
    Algorithm 1's centralised initialisation in every agent.

    * ``controllers``: plant step k-1 done -> plant step k starts (all agents, all rounds:
      what ``step_latency_ms`` measures across processes, without the transport);
    * ``wall``: the same plus the plant's integration;
    * ``solve_sum``: the sum of the solve times of all subsystems and rounds.
    """
    calls = trace.plant_calls
    ctrl = [(calls[k][0] - calls[k - 1][1]) * 1e3 for k in range(1, len(calls))]
    wall = [(calls[k][1] - calls[k - 1][1]) * 1e3 for k in range(1, len(calls))]
    sums = np.zeros(len(calls))
    for log in trace.solves.values():
        for s in log:
            if s.step < len(calls):
                sums[s.step] += s.solve_ms
    return {"controllers": ctrl, "wall": wall, "solve_sum": sums[1:].tolist()}


def helix_reference(params: RobotParams, duration: float, horizon: int) -> RunReference:
    """The helix run reference (feasible target) as the plant builds it, cached likewise."""
    return build_run_reference(
        params, HelixPath(), INITIAL_STATE, DT, duration, horizon, "feasible", default_cache_dir()
    )


def status_counts(statuses) -> dict:
    """{status: count}."""
    out: dict = {}
    for s in statuses:
        out[s] = out.get(s, 0) + 1
    return out


# -- part 1: fast solver against IPOPT --------------------------------------------------------


def pick(items: list, n: int) -> list:
    """n items spread evenly over the list (all if it has fewer)."""
    if len(items) <= n:
        return list(items)
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


def time_call(solver, z0, p):
    """(result, wall ms) of ``solver.solve(z0, p)``."""
    t0 = time.perf_counter()
    res = solver.solve(z0, p)
    return res, (time.perf_counter() - t0) * 1e3


def compare_on_problems(fast, slow, problems: list[Solve], umax: float) -> dict:
    """Time both solvers on the same problems (alternating, after one untimed call each)
    and measure how far their solutions are apart."""
    time_call(fast, problems[0].z0, problems[0].p)
    time_call(slow, problems[0].z0, problems[0].p)
    t_fast, t_slow, dz, dcost, costs, st_fast, st_slow = [], [], [], [], [], [], []
    for pr in problems:
        rf, ms_fast = time_call(fast, pr.z0, pr.p)
        rs, ms_slow = time_call(slow, pr.z0, pr.p)
        t_fast.append(ms_fast)
        t_slow.append(ms_slow)
        dz.append(float(np.max(np.abs(rf.z - rs.z))))
        dcost.append(rf.cost - rs.cost)
        costs.append(rs.cost)
        st_fast.append(rf.status)
        st_slow.append(rs.status)
    f, s = percentiles(t_fast), percentiles(t_slow)
    return {
        "n": len(problems),
        "fast_ms": f,
        "ipopt_ms": s,
        "ratio_p50": s["p50"] / f["p50"],
        "ratio_p99": s["p99"] / f["p99"],
        "max_abs_du": max(dz),
        "max_abs_du_of_bound": max(dz) / umax,
        "max_cost_gap": max(dcost),  # J_fast - J_ipopt; J = 1/2 |r|^2
        "median_cost": float(np.median(costs)),
        "fast_status": status_counts(st_fast),
        "ipopt_status": status_counts(st_slow),
    }


def compare_solvers(
    params: RobotParams, settings: MPCSettings, trace: Trace, n: int, compiled=()
) -> dict:
    """Part 1: per subsystem, the loop's own (fast) solver against IPOPT on n of the
    problems the loop solved: IPOPT with its functions interpreted (CasADi SX) and, for the
    subsystems in ``compiled``, compiled to C as the fast solver's are (``ipopt_compiled``:
    the same algorithm, so the two ratios part what the algorithm gives from what the
    compiler gives)."""
    out = {}
    for name in SUBSYSTEM_NAMES:
        fast = trace.agents[name].solver.inner
        umax = float(params.tau_max[SUBSYSTEMS[name].input_index])
        problems = pick(trace.solves[name], n)
        slow = SubsystemAgent(name, params, settings.with_(solver="ipopt")).solver
        out[name] = compare_on_problems(fast, slow, problems, umax)
        if name in compiled:
            progress(f"part 1: IPOPT with compiled functions, {name}")
            ipopt_c = settings.with_(solver="ipopt", ipopt_compiled=True)
            slow = SubsystemAgent(name, params, ipopt_c).solver
            if slow.compiled:
                out[name]["ipopt_compiled"] = compare_on_problems(fast, slow, problems, umax)
    return out


# -- part 3: centralised MPC on the same states -----------------------------------------------


def cmpc_variants(params: RobotParams, settings: MPCSettings, compiled_ipopt: bool = False) -> dict:
    """The centralised controllers to time: {key: (label, CentralisedMPC)}: the SQP
    compiled to C as the ``--controller cmpc`` process builds it (like the subsystems),
    the SQP in interpreted CasADi SX as Algorithm 1's initialisation builds it, IPOPT
    (and, with ``compiled_ipopt``, IPOPT with its functions compiled to C)."""
    out = {}
    if settings.jit:
        out["sqp_compiled"] = (
            "CMPC, sqp, compiled C",
            CentralisedMPC(params, settings, compiled=True),
        )
    out["sqp_sx"] = ("CMPC, sqp, SX (not compiled)", CentralisedMPC(params, settings))
    out["ipopt"] = (
        "CMPC, IPOPT, interpreted (SX)",
        CentralisedMPC(params, settings.with_(solver="ipopt")),
    )
    if compiled_ipopt:
        progress("part 3: CMPC's IPOPT with compiled functions")
        cm = CentralisedMPC(params, settings.with_(solver="ipopt", ipopt_compiled=True))
        if cm.solver.compiled:
            out["ipopt_compiled"] = ("CMPC, IPOPT, compiled C", cm)
    return out


def time_cmpc_chain(cm: CentralisedMPC, states: list, ref: RunReference) -> tuple[list, list, list]:
    """``cm.solve`` on the DMPC run's states in order, each warm-started from the previous
    solution shifted by one sample (as a CMPC would run). Returns (ms, solutions, statuses)."""
    times, sols, st = [], [], []
    U_prev = None
    for k, x0 in enumerate(states):
        xr, ur = ref.window(k)
        window = RefWindow(wrap_heading_reference(xr, x0[5]), ur)
        guess = None if U_prev is None else shift_plan(U_prev, 1)
        t0 = time.perf_counter()
        U, res = cm.solve(x0, window, guess)
        times.append((time.perf_counter() - t0) * 1e3)
        sols.append(U)
        st.append(res.status)
        U_prev = U
    return times, sols, st


def dmpc_vs_cmpc(
    params: RobotParams,
    settings: MPCSettings,
    trace: Trace,
    ref: RunReference,
    compiled_ipopt: bool = False,
) -> dict:
    """Part 3: CMPC steps (sqp, ipopt) on the DMPC run's states against the DMPC steps."""
    dm = step_times(trace)
    out = {
        "horizon": settings.horizon,
        "rounds": settings.rounds,
        "dmpc_solve_sum_ms": percentiles(dm["solve_sum"]),
        "dmpc_controllers_ms": percentiles(dm["controllers"]),
        "cmpc": {},
    }
    sols = {}
    for key, (label, cm) in cmpc_variants(params, settings, compiled_ipopt).items():
        times, sols[key], st = time_cmpc_chain(cm, trace.states, ref)
        s = percentiles(times[1:])  # step 0 left out as for DMPC
        out["cmpc"][key] = {
            "label": label,
            "ms": s,
            "status": status_counts(st),
            "ratio_solve_sum": out["dmpc_solve_sum_ms"]["p50"] / s["p50"],
            "ratio_controllers": out["dmpc_controllers_ms"]["p50"] / s["p50"],
        }
    ref_key = "sqp_compiled" if "sqp_compiled" in sols else "sqp_sx"
    out["max_abs_du_sqp_vs_ipopt"] = float(
        max(np.max(np.abs(a - b)) for a, b in zip(sols[ref_key], sols["ipopt"], strict=True))
    )
    out["paper"] = {
        "dmpc_ms": PAPER_DMPC_MS,
        "cmpc_ms": PAPER_CMPC_MS,
        "ratio": PAPER_DMPC_MS / PAPER_CMPC_MS,
    }
    return out


# -- parts 2, 4, 6: launch.py runs --------------------------------------------------------------


def _launch_cmd(run_dir: Path, duration: float, flags=()) -> list[str]:
    """The ``launch.py --quiet`` command of a bench run into run_dir."""
    return [
        sys.executable,
        str(ROOT / "launch.py"),
        "--duration",
        f"{duration:g}",
        "--quiet",
        "--out",
        str(run_dir),
        *flags,
    ]


def _wait_launch(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str]:
    """(exit code, last stderr line if it failed) of launch.py; past timeout s it is stopped
    (Ctrl-C, then killed after 30 s) and the code is None."""
    try:
        _, stderr = proc.communicate(timeout=timeout)
        code = proc.returncode
        err = (stderr.strip().splitlines() or [""])[-1] if code else ""
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # launch.py stops its processes on Ctrl-C
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        code, err = None, f"timed out after {timeout:g} s"
    return code, err


def _launch_cpu(run_dir: Path, code: int | None, samples) -> dict | None:
    """CPU per step by process of a completed run, from the /proc samples and its recorded
    state stamps (None when the run failed or has no recording)."""
    if not ((run_dir / "run.mcap").is_file() and code == 0):
        return None
    stamps = [
        m.data["stamp_ns"]
        for m in read_messages(str(run_dir / "run.mcap"), valid_only=True)
        if kind_of(m.topic) == "state"
    ]
    return cpu_per_step(samples, stamps)


def run_launch(run_dir: Path, duration: float, flags=(), timeout: float = 900.0) -> dict:
    """One ``launch.py --quiet`` run as a subprocess into run_dir (replaced if it holds an
    earlier run of this bench). Returns the exit code, the last error line, the summary."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    cmd = _launch_cmd(run_dir, duration, flags)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    sampler = CpuSampler(proc.pid)
    sampler.start()
    try:
        code, err = _wait_launch(proc, timeout)
    finally:
        sampler.stop()
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    cpu = _launch_cpu(run_dir, code, sampler.samples)
    return {
        "cmd": " ".join(["launch.py", *cmd[2:]]),
        "exit": code,
        "error": err,
        "wall_s": time.perf_counter() - t0,
        "summary": summary,
        "cpu": cpu,
        "dir": run_dir,
    }


#: a step's phases, in order: (key, what it ends with), each from the state's stamp
PHASES = (
    ("agents_have_state", "the last agent has the state"),
    ("round0_sent", "the last agent has sent its round-0 plan"),
    ("finals_sent", "the last agent has sent its final plan"),
    ("plant_has_plans", "the plant has every final plan (the step latency)"),
)


def step_phases(run_dir: Path) -> dict | None:
    """Where a lockstep step's time goes, from a run's recording: for each step with every
    subsystem's final plan, ms from the state's ``stamp_ns`` to the end of each of
    ``PHASES`` (the plans' ``state_recv_ns`` and ``stamp_ns``, the thrust's
    ``plans_in_ns``: all wall clocks of one machine), as percentiles; None without plans."""
    from common.recording.mcap_io import read_run

    try:
        entries = read_run(run_dir).entries
    except (OSError, ValueError):
        return None
    states, round0, finals, thrusts = {}, {}, {}, {}
    for e in entries:
        d = e.data
        if not isinstance(d, dict) or d.get("resent") or "/foxglove/" in e.topic:
            continue
        kind = e.topic.split("/")[2]
        if kind == "state":
            states.setdefault(d["seq"], d)
        elif kind == "round" and d.get("round") == 0:
            round0.setdefault(d["seq"], []).append(d)
        elif kind == "plan":
            finals.setdefault(d["seq"], []).append(d)
        elif kind == "thrust":
            thrusts[d["seq"]] = d
    n = len(SUBSYSTEM_NAMES)
    rows = {key: [] for key, _ in PHASES}
    for k, th in thrusts.items():
        fs, r0 = finals.get(k, []), round0.get(k, [])
        if k not in states or len(fs) < n or len(r0) < n:
            continue
        t0 = states[k]["stamp_ns"]
        ends = (
            max(f["state_recv_ns"] for f in fs),
            max(r["stamp_ns"] for r in r0),
            max(f["stamp_ns"] for f in fs),
            th["plans_in_ns"],
        )
        for (key, _), end in zip(PHASES, ends, strict=True):
            rows[key].append((end - t0) / 1e6)
    if not rows[PHASES[0][0]]:
        return None
    return {key: percentiles(v) for key, v in rows.items()}


def launch_figures(run: dict) -> dict:
    """The figures of a launch run this bench reports."""
    s = run["summary"]
    lat = s.get("latency_ms") or {}
    return {
        "exit": run["exit"],
        "error": run["error"],
        "wall_s": run["wall_s"],
        "steps": s.get("steps"),
        "completed": s.get("completed"),
        "step_latency_ms": s.get("step_latency_ms"),
        "plan_hop_ms": lat.get("plan_hop"),
        "state_hop_ms": lat.get("state_hop"),
        "rms_position_error_m": s.get("rms_position_error_m"),
        "max_position_error_m": s.get("max_position_error_m"),
        "deliveries_per_step": s.get("deliveries_per_step"),
        "rounds_used": s.get("rounds_used"),
        "cpu": run.get("cpu"),
        "phases_ms": step_phases(run["dir"]),
        "cmd": run["cmd"],
    }


def in_process_vs_zenoh(trace: Trace, launch: dict) -> dict:
    """Part 2: the in-process DMPC step against the step across processes."""
    st = step_times(trace)
    ctrl, wall = percentiles(st["controllers"]), percentiles(st["wall"])
    zen = launch["step_latency_ms"] or {}
    ratio = zen["p50"] / ctrl["p50"] if zen.get("p50") else None
    return {
        "in_process_controllers_ms": ctrl,
        "in_process_wall_ms": wall,
        "zenoh_step_latency_ms": zen,
        "ratio_p50": ratio,
    }


def rounds_sweep(cfg: BenchConfig, out: Path, default_run: dict) -> dict:
    """Part 6: one lockstep launch.py run per K, every round every step (``--round-tol
    0``); the default K reuses part 2's run when that is the default's behaviour too (a
    default tolerance of 0) and has the same duration. The default K runs last, right
    before part 7's pairs, whose first every-round run it is (``early_stop_run``); the
    result is in the order of K."""
    res = {}
    defaults = MPCSettings()
    for K in sorted(cfg.rounds, key=lambda k: (k == defaults.rounds, k)):
        if K == defaults.rounds and defaults.round_tol == 0 and cfg.rounds_s == cfg.launch_s:
            res[K] = dict(default_run, reused="part 2's run")
            continue
        flags = ["--rounds", str(K), "--round-tol", "0"]
        progress(f"  rounds K = {K}: launch.py {' '.join(flags)} --duration {cfg.rounds_s:g}")
        res[K] = launch_figures(
            run_launch(out / f"rounds-{K}", cfg.rounds_s, flags, cfg.launch_timeout_s)
        )
    return dict(sorted(res.items()))


# -- part 5: horizon sweep ----------------------------------------------------------------------


def mean_iterations(trace: Trace) -> float | None:
    """Mean solver iterations per solve over the whole run."""
    its = [s.iterations for log in trace.solves.values() for s in log]
    return float(np.mean(its)) if its else None


def horizon_sweep(params: RobotParams, cfg: BenchConfig) -> dict:
    """Part 5: in-process DMPC (default settings but ``jit=False``: interpreted CasADi SX, no
    compilation) for each N, each with the helix reference built for that horizon."""
    res = {}
    for N in cfg.horizons:
        progress(f"  horizon N = {N}: {cfg.horizon_s:g} s of helix, in process, jit=False")
        settings = MPCSettings(horizon=N, jit=False)
        ref = helix_reference(params, cfg.horizon_s, N)
        t0 = time.perf_counter()
        trace = instrumented_run(params, settings, ref)
        st = step_times(trace)
        res[N] = {
            "controllers_ms": percentiles(st["controllers"]),
            "solve_sum_ms": percentiles(st["solve_sum"]),
            "mean_iterations": mean_iterations(trace),
            "steps": trace.steps,
            "planned_steps": ref.steps,
            "error": trace.error,
            "wall_s": time.perf_counter() - t0,
        }
    return res


# -- the table ----------------------------------------------------------------------------------


def ms(v) -> str:
    """A time in ms, 3 significant digits ('-' if missing)."""
    return "-" if v is None else f"{v:.3g} ms"


def num(v, digits: int = 3) -> str:
    """A number, ``digits`` significant digits ('-' if missing)."""
    return "-" if v is None else f"{v:.{digits}g}"


def centimetres(v) -> str:
    """A length given in m, in cm ('-' if missing)."""
    return "-" if v is None else f"{v * 100:.3g} cm"


def row(part, bench, case, p50="", p99="", ratio="", notes="") -> list:
    """One table row."""
    return [str(part), bench, case, p50, p99, ratio, notes]


def statuses(counts: dict) -> str:
    """{'ok': 98, 'max_iter': 2} -> 'ok 98, max_iter 2'."""
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


def rows_solvers(r: dict, jit: bool) -> list:
    """Part 1: per subsystem, the fast solver, then IPOPT interpreted (and compiled)."""
    fast = "sqp, compiled C" if jit else "sqp, SX (jit=False)"
    out = []
    for name, c in r.items():
        notes = (
            f"n = {c['n']}; max abs du = {c['max_abs_du']:.2g} "
            f"({c['max_abs_du_of_bound'] * 100:.2g} % of the bound); "
            f"max cost gap J_fast - J_IPOPT = {c['max_cost_gap']:.2g} "
            f"(median J {c['median_cost']:.2g})"
        )
        out.append(
            row(
                1,
                "solver, same problems",
                f"{name}: fast ({fast})",
                ms(c["fast_ms"]["p50"]),
                ms(c["fast_ms"]["p99"]),
                "",
                f"status {statuses(c['fast_status'])}; IPOPT status {statuses(c['ipopt_status'])}",
            )
        )
        variants = [("interpreted (SX)", c, notes)]
        cc = c.get("ipopt_compiled")
        if cc is not None:
            variants.append(
                (
                    "compiled C",
                    cc,
                    f"its NLP functions generated by CasADi, cc -O0; max abs du vs fast "
                    f"{cc['max_abs_du']:.2g}; status {statuses(cc['ipopt_status'])}",
                )
            )
        for label, v, why in variants:
            out.append(
                row(
                    1,
                    "solver, same problems",
                    f"{name}: IPOPT, {label}",
                    ms(v["ipopt_ms"]["p50"]),
                    ms(v["ipopt_ms"]["p99"]),
                    f"IPOPT/fast {num(v['ratio_p50'])} (p99 {num(v['ratio_p99'])})",
                    why,
                )
            )
    return out


def rows_transport(r: dict, launch_s: float, cores: int) -> list:
    """Part 2: in process (with and without the plant) and across processes."""
    z = r["zenoh_step_latency_ms"]
    return [
        row(
            2,
            "DMPC step",
            "one process (run_dmpc), controllers only",
            ms(r["in_process_controllers_ms"]["p50"]),
            ms(r["in_process_controllers_ms"]["p99"]),
            "",
            "plant step k-1 done -> plant step k starts; "
            f"n = {r['in_process_controllers_ms']['n']}; the 5 agents one after the other",
        ),
        row(
            2,
            "DMPC step",
            "one process (run_dmpc), with plant",
            ms(r["in_process_wall_ms"]["p50"]),
            ms(r["in_process_wall_ms"]["p99"]),
            "",
            "adds the plant's RK4 (10 sub-steps) and allocation",
        ),
        row(
            2,
            "DMPC step",
            f"across processes over Zenoh (launch.py, {launch_s:g} s)",
            ms(z.get("p50")),
            ms(z.get("p99")),
            f"Zenoh/one process {num(r['ratio_p50'])}",
            "summary step_latency_ms: state sent -> last final plan in, "
            f"n = {z.get('n')}; 5 agent processes on {cores} cores",
        ),
    ]


def rows_cmpc(r: dict) -> list:
    """Part 3: the DMPC step, each CMPC variant with the ratio, the paper's figures."""
    ss, cc = r["dmpc_solve_sum_ms"], r["dmpc_controllers_ms"]
    N, K = r["horizon"], r["rounds"]
    out = [
        row(
            3,
            "DMPC vs CMPC",
            f"DMPC step: sum of the 5 agents' solves, <= {K} rounds",
            ms(ss["p50"]),
            ms(ss["p99"]),
            "",
            f"same states as the CMPC rows, n = {ss['n']}",
        ),
        row(
            3,
            "DMPC vs CMPC",
            "DMPC step: wall, one process",
            ms(cc["p50"]),
            ms(cc["p99"]),
            "",
            "as part 2",
        ),
    ]
    for c in r["cmpc"].values():
        out.append(
            row(
                3,
                "DMPC vs CMPC",
                f"{c['label']}, N = {N}, {5 * N} decision variables",
                ms(c["ms"]["p50"]),
                ms(c["ms"]["p99"]),
                f"DMPC/CMPC {num(c['ratio_solve_sum'], 2)} (solves), "
                f"{num(c['ratio_controllers'], 2)} (wall)",
                f"warm start: previous solution shifted; status {statuses(c['status'])}",
            )
        )
    p = r["paper"]
    out.append(
        row(
            3,
            "DMPC vs CMPC",
            "paper, Table 2 (DMPC vs CMPC)",
            f"{p['dmpc_ms']:g} ms vs {p['cmpc_ms']:g} ms",
            "",
            f"DMPC/CMPC {p['ratio']:.3f}",
            f"max abs du CMPC sqp vs IPOPT here: {r['max_abs_du_sqp_vs_ipopt']:.2g}",
        )
    )
    return out


def rows_hops(launch: dict) -> list:
    """Part 4: the plan and state hops of the launch run."""
    out = []
    for key, label, what in (
        ("plan_hop_ms", "plan", "agent sends final plan -> plant receives it"),
        ("state_hop_ms", "state", "plant sends state -> agent receives it"),
    ):
        h = launch.get(key) or {}
        out.append(
            row(
                4,
                "Zenoh hop",
                f"{label} message",
                ms(h.get("p50")),
                ms(h.get("p99")),
                "",
                f"{what}; n = {h.get('n')}, max {ms(h.get('max'))}",
            )
        )
    return out


def outcome(steps, planned, error) -> str:
    """'50/50 steps', or how the run stopped early."""
    return f"{steps}/{planned} steps" + (f"; stopped: {error}" if error else "")


def rows_horizon(r: dict, horizon_s: float) -> list:
    """Part 5: one row per N, the ratio against the default horizon."""
    base = r.get(DEFAULT_HORIZON) or next(iter(r.values()))
    base_n = DEFAULT_HORIZON if DEFAULT_HORIZON in r else next(iter(r))
    out = []
    for N, h in r.items():
        c = h["controllers_ms"]
        ratio = (
            f"x{num(c['p50'] / base['controllers_ms']['p50'])} vs N = {base_n}"
            if c["p50"] and base["controllers_ms"]["p50"]
            else ""
        )
        notes = (
            f"solves {ms(h['solve_sum_ms']['p50'])}, {num(h['mean_iterations'], 2)} "
            f"SQP iterations per solve; {outcome(h['steps'], h['planned_steps'], h['error'])}"
        )
        out.append(
            row(
                5,
                f"step vs N (one process, jit=False, {horizon_s:g} s, reference built per N)",
                f"N = {N}",
                ms(c["p50"]),
                ms(c["p99"]),
                ratio,
                notes,
            )
        )
    return out


def rows_rounds(r: dict, rounds_s: float) -> list:
    """Part 6: one row per K, the latency ratio against the first K."""
    first = next(iter(r.values()))["step_latency_ms"] or {}
    out = []
    for K, x in r.items():
        lat = x["step_latency_ms"] or {}
        ratio = (
            f"x{num(lat['p50'] / first['p50'])} vs K = {next(iter(r))}"
            if lat.get("p50") and first.get("p50")
            else ""
        )
        ok = "completed" if x["exit"] == 0 else f"failed ({x['exit']}): {x['error']}"
        notes = (
            f"error over the whole run: RMS {centimetres(x['rms_position_error_m'])}, "
            f"max {centimetres(x['max_position_error_m'])}; {x['steps']} steps, {ok}"
            + (f"; {x['reused']}" if x.get("reused") else "")
        )
        out.append(
            row(
                6,
                f"rounds (launch.py, lockstep, {rounds_s:g} s)",
                f"K = {K}, every round",
                ms(lat.get("p50")),
                ms(lat.get("p99")),
                ratio,
                notes,
            )
        )
    return out


def _rows_cpu_by_process(results: dict, cfg: BenchConfig) -> list:
    """Part 7: CPU per step of each process in the default launch run."""
    out = []
    c = results["launch"].get("cpu")
    if c:
        for role, v in c["ms_per_step"].items():
            what = "also the Zenoh router of the run" if role == "launch" else ""
            out.append(
                row(
                    7,
                    f"CPU per step (launch.py, {default_rounds()}, {cfg.launch_s:g} s)",
                    role,
                    ms(v),
                    "",
                    f"{100 * v / c['total_ms_per_step']:.0f} % of all",
                    what,
                )
            )
    return out


def _rows_cpu_by_rounds(results: dict, cores: int) -> list:
    """Part 7: CPU per step of all processes for each K, and the floor it sets on the step."""
    out = []
    for K, x in results["rounds"].items():
        ck, lat = x.get("cpu"), x.get("step_latency_ms") or {}
        if ck:
            floor = ck["total_ms_per_step"] / cores
            out.append(
                row(
                    7,
                    "CPU per step, all processes",
                    f"K = {K}, every round",
                    ms(ck["total_ms_per_step"]),
                    "",
                    f"/ {cores} cores = {ms(floor)} floor",
                    f"step latency p50 {ms(lat.get('p50'))}; "
                    f"{_deliveries(x)} deliveries a step; "
                    f"wall {ms(ck['wall_ms_per_step'])} per step; "
                    f"{ck['steps']} steps in {ck['window_s']:.1f} s sampled",
                )
            )
    return out


def _deliveries(x: dict) -> str:
    d = x.get("deliveries_per_step") or {}
    return f"{d['total']:.0f}" if d.get("total") is not None else ""


def default_rounds() -> str:
    """The default exchange, as a table's label: K = 3, or K <= 3 with --round-tol."""
    d = MPCSettings()
    if d.round_tol == 0:
        return f"K = {d.rounds}"
    return f"K <= {d.rounds}, --round-tol {d.round_tol:g}"


def early_stop_run(cfg: BenchConfig, out: Path, just_before: dict | None = None) -> dict:
    """Part 7: every round (``--rounds K --round-tol 0``, K the default) against rounds that
    stop when the plans agree (``--round-tol``), run back to back in ``cfg.stop_pairs``
    pairs, the order alternating (every, early; early, every; ...): the machine's speed
    drifts within a benchmark (one run of part 2 took 1.7x the CPU of part 6's a few
    minutes later), and a drift then falls on both alike. ``just_before``: the every-round
    run of part 6 that ran right before (the first pair's). The figures of the first
    early-stop run, with ``pairs``: each run's deliveries and CPU per step."""
    K = MPCSettings().rounds
    flags = {
        "every": ["--rounds", str(K), "--round-tol", "0"],
        "early": ["--round-tol", f"{cfg.round_tol:g}"],
    }
    runs: dict = {"every": [], "early": []}
    for i in range(cfg.stop_pairs):
        for which in ("every", "early") if i % 2 == 0 else ("early", "every"):
            if i == 0 and which == "every" and just_before is not None:
                progress(f"  pair 1: every round is part 6's K = {K} run, just before")
                runs["every"].append(just_before)
                continue
            progress(
                f"  pair {i + 1}: launch.py {' '.join(flags[which])} --duration {cfg.rounds_s:g}"
            )
            run = launch_figures(
                run_launch(
                    out / f"stop-{i}-{which}", cfg.rounds_s, flags[which], cfg.launch_timeout_s
                )
            )
            runs[which].append(run)
    pairs = {
        which: [
            {
                "deliveries_per_step": (r.get("deliveries_per_step") or {}).get("total"),
                "cpu_ms_per_step": (r.get("cpu") or {}).get("total_ms_per_step"),
                "step_latency_ms": r.get("step_latency_ms"),
                "rounds_used": r.get("rounds_used"),
                "exit": r["exit"],
            }
            for r in rs
        ]
        for which, rs in runs.items()
    }
    return dict(runs["early"][0], round_tol=cfg.round_tol, rounds=K, pairs=pairs)


def pair_means(early: dict) -> dict | None:
    """The mean deliveries and CPU per step of each side of part 7's pairs, and their
    ratios (early stop / every round); None when a run gave no figure."""
    out = {}
    for which, rs in early["pairs"].items():
        d = [r["deliveries_per_step"] for r in rs]
        c = [r["cpu_ms_per_step"] for r in rs]
        if not rs or None in d or None in c:
            return None
        out[which] = {"deliveries": float(np.mean(d)), "cpu_ms": float(np.mean(c)), "cpu_each": c}
    out["ratio"] = {k: out["early"][k] / out["every"][k] for k in ("deliveries", "cpu_ms")}
    return out


#: part 7's run with the estimator in the loop: the sensors of a real robot
ESTIMATOR_FLAGS = ("--sensors", "default")


def estimator_run(cfg: BenchConfig, out: Path) -> dict:
    """Part 7: a launch.py run with the estimator in the loop (``ESTIMATOR_FLAGS``: the
    controllers plan on its state, not the truth) and the planner, as long as part 6's."""
    progress(f"  launch.py {' '.join(ESTIMATOR_FLAGS)} --duration {cfg.rounds_s:g}")
    run = run_launch(out / "estimator", cfg.rounds_s, ESTIMATOR_FLAGS, cfg.launch_timeout_s)
    return launch_figures(run)


def _rows_estimator(results: dict) -> list:
    """Part 7: the step latency with the estimator and the planner in the loop."""
    x = results.get("estimator")
    if x is None:
        return []
    lat = x.get("step_latency_ms") or {}
    c = x.get("cpu") or {}
    ok = "completed" if x["exit"] == 0 else f"failed ({x['exit']}): {x['error']}"
    return [
        row(
            7,
            "step latency, estimator in the loop",
            f"launch.py {' '.join(ESTIMATOR_FLAGS)} ({default_rounds()}, lockstep)",
            ms(lat.get("p50")),
            ms(lat.get("p99")),
            "",
            f"the estimator's state -> the plant has every final plan; CPU of all processes "
            f"{ms(c.get('total_ms_per_step'))} a step (estimator "
            f"{ms((c.get('ms_per_step') or {}).get('estimator'))}); RMS error (whole run) "
            f"{centimetres(x['rms_position_error_m'])}; {x['steps']} steps, {ok}",
        )
    ]


def _rows_early_stop(results: dict) -> list:
    """Part 7: deliveries and CPU per step, every round (K = default, --round-tol 0) beside
    rounds that stop when the plans agree, means of the pairs run back to back."""
    early = results.get("early_stop")
    means = pair_means(early) if early and "pairs" in early else None
    if means is None:
        return []
    K = early["rounds"]
    n = len(early["pairs"]["early"])
    out = []
    stop = f"K <= {K}, --round-tol {early['round_tol']:g}"
    for label, which in ((f"K = {K}, --round-tol 0", "every"), (stop, "early")):
        m = means[which]
        used: dict = {}
        for r in early["pairs"][which]:
            for k, v in (r["rounds_used"] or {}).items():
                used[k] = used.get(k, 0) + v
        out.append(
            row(
                7,
                "deliveries and CPU per step",
                label,
                f"{m['deliveries']:.0f}",
                ms(m["cpu_ms"]),
                "",
                f"deliveries (p50 column), CPU of all processes (p99 column): means of {n} "
                f"run(s) (CPU {', '.join(ms(c) for c in m['cpu_each'])}); rounds used "
                f"{', '.join(f'{k}: {v}' for k, v in used.items()) or '-'}",
            )
        )
    out.append(
        row(
            7,
            "deliveries and CPU per step",
            "early stop / every round",
            f"x{num(means['ratio']['deliveries'])}",
            f"x{num(means['ratio']['cpu_ms'])}",
            "",
            f"the ratio of each (below 0.6: 40 % fewer); {n} pair(s) back to back, the order "
            "alternating",
        )
    )
    return out


def _rows_message_cost(results: dict) -> list:
    """Part 7: what one Zenoh message costs its publisher, the router and a subscriber
    (``subscriber_in_order``: one whose callback runs in Zenoh's network thread)."""
    m = results["cpu"]["message_cost"]
    label = {"subscriber": "subscriber", "subscriber_in_order": "subscriber, in order"}
    return [
        row(
            7,
            "Zenoh CPU per message",
            label.get(who, who),
            f"{m[who + '_us']:.0f} us",
            "",
            "",
            f"{m['messages']} messages of {m['size_bytes']} B at {m['rate_hz']:g} Hz, "
            "four processes on loopback (python -m bench.cpu)",
        )
        for who in ("publisher", "router", "subscriber", "subscriber_in_order")
    ]


def rows_cpu(results: dict, cfg: BenchConfig) -> list:
    """Part 7: CPU per step by process in the default launch run, the total for each K, and
    Zenoh's CPU per message; the floor they set on the step latency."""
    cores = results["cpu"]["cores"]
    return (
        _rows_cpu_by_process(results, cfg)
        + _rows_cpu_by_rounds(results, cores)
        + _rows_early_stop(results)
        + _rows_phases(results)
        + _rows_estimator(results)
        + _rows_message_cost(results)
    )


def _rows_phases(results: dict) -> list:
    """Part 7: where a step's time goes, every round beside rounds that stop early."""
    K = MPCSettings().rounds
    out = []
    for label, x in (
        (f"K = {K}, --round-tol 0", results["rounds"].get(K)),
        ("--round-tol " + f"{results['early_stop']['round_tol']:g}", results.get("early_stop")),
    ):
        phases = (x or {}).get("phases_ms")
        if not phases:
            continue
        for key, what in PHASES:
            p = phases[key]
            out.append(
                row(
                    7,
                    f"a step's phases ({label})",
                    what,
                    ms(p["p50"]),
                    ms(p["p99"]),
                    "",
                    f"from the state's stamp; n = {p['n']} steps (from the recording)",
                )
            )
    return out


def rows_floor(results: dict) -> list:
    """Part 8: each row of the floor; beside the last (the whole pattern, the solves' CPU
    and a recorder), the default launch run's step latency and CPU against it."""
    fl = results.get("floor")
    if not fl:
        return []
    out = []
    run = results["launch"]
    lat, cpu = run.get("step_latency_ms") or {}, (run.get("cpu") or {}).get("total_ms_per_step")
    for i, r in enumerate(fl["rows"]):
        c = r["cpu_ms_per_step"]
        agent = float(np.mean([c[a] for a in floor.AGENTS]))
        parts = f"agent {ms(agent)}, plant {ms(c['plant'])}, router {ms(c['router'])}"
        if "recorder" in c:
            parts += f", recorder {ms(c['recorder'])}"
        ratio = ""
        if i == len(fl["rows"]) - 1 and lat.get("p50") and r["p50_ms"]:
            ratio = f"launch run/floor {num(lat['p50'] / r['p50_ms'])} (p99 "
            ratio += f"{num(lat['p99'] / r['p99_ms'])})"
            if cpu:
                ratio += f", CPU {num(cpu / r['cpu_total_ms_per_step'])}"
        out.append(
            row(
                8,
                "the floor: a step's messages, no work (bench.floor)",
                r["case"] + (f" ({fl['solve_us']:.0f} us)" if r["solve_us"] else ""),
                ms(r["p50_ms"]),
                ms(r["p99_ms"]),
                ratio,
                f"CPU {ms(r['cpu_total_ms_per_step'])} a step of all its processes ({parts}); "
                f"{r['steps']} steps, lockstep",
            )
        )
    return out


def header_lines(machine: dict, cfg: BenchConfig, quick: bool, reference: dict) -> list[str]:
    """The machine, how fast it is today, and the run's settings, above the table."""
    s = MPCSettings()
    fast = "compiled C" if cfg.jit else "interpreted SX"
    return [
        f"**Measured:** {time.strftime('%Y-%m-%d %H:%M %Z')}",
        describe_reference(reference),
        f"**Machine:** {machine['cpu']}, {machine['cores']} cores "
        f"({machine['cores_usable']} usable), Python {machine['python']}, "
        f"casadi {machine['casadi']} (numpy {machine['numpy']}, daqp {machine['daqp']}, "
        f"eclipse-zenoh {machine['eclipse-zenoh']}); "
        f"1-min load average before the run {machine['load_1min_start']}",
        f"**Run:** {'quick' if quick else 'full'}; helix, feasible target; "
        f"DMPC {s.formulation}, N = {s.horizon}, K = {s.rounds} rounds at most (--round-tol "
        f"{s.round_tol:g}), alpha = {s.mixing}, "
        f"fast solver = Gauss-Newton SQP + DAQP (<= {s.max_iter} iterations, {fast}); "
        "in-process step times leave out step 0 (it also holds the centralised initialisation)",
    ]


def markdown_table(machine: dict, cfg: BenchConfig, quick: bool, results: dict) -> str:
    """The one table: the machine on top, then a row per measurement."""
    rows = (
        rows_solvers(results["solvers"], cfg.jit)
        + rows_transport(results["transport"], cfg.launch_s, machine["cores"])
        + rows_cmpc(results["cmpc"])
        + rows_hops(results["launch"])
        + rows_horizon(results["horizon"], cfg.horizon_s)
        + rows_rounds(results["rounds"], cfg.rounds_s)
        + rows_cpu(results, cfg)
        + rows_floor(results)
    )
    lines = header_lines(machine, cfg, quick, results["reference"]) + [
        "",
        "| # | benchmark | case | p50 | p99 | ratio | notes |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]
    return "\n".join(lines)


# -- plots --------------------------------------------------------------------------------------


def _pyplot():
    """matplotlib with the Agg backend, or None if it is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _scale_y(ax, values) -> None:
    """Log y axis if the finite positive values span more than a factor of 20."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x) and x > 0])
    if v.size and v.max() > 20 * v.min():
        ax.set_yscale("log")


def plot_solvers(plt, r: dict, path: Path) -> None:
    """Bars: p50 solve time per subsystem, fast vs IPOPT, whiskers to p99 (log scale)."""
    names = list(r)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 4))
    for off, key, label in ((-0.2, "fast_ms", "fast (SQP + DAQP)"), (0.2, "ipopt_ms", "IPOPT")):
        p50 = np.array([r[n][key]["p50"] for n in names])
        p99 = np.array([r[n][key]["p99"] for n in names])
        ax.bar(x + off, p50, 0.4, yerr=[np.zeros_like(p50), p99 - p50], capsize=3, label=label)
    ax.set_xticks(x, names)
    ax.set_yscale("log")
    ax.set_ylabel("solve time (ms), bar p50, whisker p99")
    ax.set_title("Subsystem solve time on the same problems")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_horizon(plt, r: dict, horizon_s: float, path: Path) -> None:
    """Step time (p50, whisker to p99) and solve sum against N; early-stopped runs hollow."""
    Ns = np.array(list(r))
    p50 = np.array([r[n]["controllers_ms"]["p50"] or np.nan for n in Ns])
    p99 = np.array([r[n]["controllers_ms"]["p99"] or np.nan for n in Ns])
    solves = np.array([r[n]["solve_sum_ms"]["p50"] or np.nan for n in Ns])
    failed = np.array([r[n]["error"] is not None for n in Ns])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.errorbar(
        Ns,
        p50,
        yerr=[np.zeros_like(p50), p99 - p50],
        fmt="-o",
        capsize=3,
        label="DMPC step, one process (p50, to p99)",
    )
    ax.plot(Ns, solves, "--s", label="sum of the 15 solve times (p50)")
    if failed.any():
        ax.plot(
            Ns[failed],
            p50[failed],
            "o",
            ms=12,
            mfc="none",
            mec="red",
            label="run left the model's domain early",
        )
    _scale_y(ax, np.r_[p50, p99, solves])
    ax.set_xlabel("horizon N (samples of 0.1 s)")
    ax.set_ylabel("time per step (ms)")
    ax.set_title(f"DMPC step cost vs horizon (jit=False, {horizon_s:g} s of helix each)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_rounds(plt, r: dict, rounds_s: float, path: Path) -> None:
    """Two panels against K: RMS position error (whole run) and step latency p50/p99."""
    Ks = list(r)
    rms = [
        np.nan if r[k]["rms_position_error_m"] is None else r[k]["rms_position_error_m"] * 100
        for k in Ks
    ]
    lat = [r[k]["step_latency_ms"] or {} for k in Ks]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8))
    a1.plot(Ks, rms, "-o")
    a1.set_xlabel("exchange rounds K")
    a1.set_ylabel("RMS position error, whole run (cm)")
    _scale_y(a1, rms)
    for k, v in zip(Ks, rms, strict=True):
        if not np.isfinite(v):
            a1.annotate("failed", (k, a1.get_ylim()[0]), color="red", ha="center")
    a2.plot(Ks, [v.get("p50") or np.nan for v in lat], "-o", label="p50")
    a2.plot(Ks, [v.get("p99") or np.nan for v in lat], "--s", label="p99")
    a2.set_xlabel("exchange rounds K")
    a2.set_ylabel("step latency (ms)")
    a2.legend()
    for a in (a1, a2):
        a.set_xticks(Ks)
        a.grid(alpha=0.3)
    fig.suptitle(f"launch.py --rounds K, lockstep, {rounds_s:g} s of helix")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_plots(results: dict, cfg: BenchConfig, out: Path) -> list[str]:
    """The three PNGs; none (with a note on stderr) if matplotlib is missing."""
    plt = _pyplot()
    if plt is None:
        progress("matplotlib is not installed: no plots written")
        return []
    paths = {
        "solvers": out / "solvers.png",
        "horizon": out / "horizon.png",
        "rounds": out / "rounds.png",
    }
    plot_solvers(plt, results["solvers"], paths["solvers"])
    plot_horizon(plt, results["horizon"], cfg.horizon_s, paths["horizon"])
    plot_rounds(plt, results["rounds"], cfg.rounds_s, paths["rounds"])
    return [str(p) for p in paths.values()]


# -- the whole benchmark ------------------------------------------------------------------------


def headline(results: dict) -> dict:
    """The figures the docs quote: part 3's DMPC solves against the compiled CMPC, part 2's
    step latency across processes, part 6's every round at the default K, part 8's floor."""
    cm = results["cmpc"]
    central = cm["cmpc"].get("sqp_compiled") or cm["cmpc"]["sqp_sx"]
    lat = results["launch"].get("step_latency_ms") or {}
    every = results["rounds"].get(MPCSettings().rounds) or {}
    floor_rows = (results.get("floor") or {}).get("rows") or [{}]
    return {
        "dmpc_solves_p50_ms": cm["dmpc_solve_sum_ms"]["p50"],
        "cmpc_p50_ms": central["ms"]["p50"],
        "cmpc_label": central["label"],
        "dmpc_over_cmpc": central["ratio_solve_sum"],
        "paper_dmpc_over_cmpc": cm["paper"]["ratio"],
        "step_latency_p50_ms": lat.get("p50"),
        "step_latency_p99_ms": lat.get("p99"),
        "every_round_p50_ms": (every.get("step_latency_ms") or {}).get("p50"),
        "rounds": MPCSettings().rounds,
        "floor_p50_ms": floor_rows[-1].get("p50_ms"),
        "floor_case": floor_rows[-1].get("case"),
    }


#: the conditions of every figure of this benchmark, in words
CONDITIONS = "ideal model, perfect state, helix, lockstep; in one process and over Zenoh"


def run_benchmark(cfg: BenchConfig, out: Path, quick: bool = False, argv=None) -> dict:
    """Every phase in turn; returns the report (also written to out/speed.json, its top
    the date, commit, machine, command and conditions of ``bench.record``)."""
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    params = RobotParams()
    settings = MPCSettings(jit=cfg.jit)
    machine = machine_info()
    results: dict = {}
    progress("CPU-speed reference: a fixed compiled solve and a fixed Python loop")
    results["reference"] = speed_reference()

    progress(f"collecting problems: in-process coop DMPC, {cfg.collect_s:g} s of helix")
    ref = helix_reference(params, cfg.collect_s, settings.horizon)
    trace = instrumented_run(params, settings, ref)
    if trace.error:
        raise RuntimeError(f"the in-process DMPC run failed: {trace.error}")
    progress(f"part 1/8: fast solver vs IPOPT on {cfg.problems} problems per subsystem")
    results["solvers"] = compare_solvers(params, settings, trace, cfg.problems, cfg.ipopt_compiled)
    progress(f"part 3/8: centralised MPC on the {trace.steps} states of that run (sqp, ipopt)")
    results["cmpc"] = dmpc_vs_cmpc(params, settings, trace, ref, cfg.cmpc_ipopt_compiled)
    progress(f"part 2/8 + 4/8: launch.py --duration {cfg.launch_s:g} (processes over Zenoh)")
    results["launch"] = launch_figures(
        run_launch(out / "launch", cfg.launch_s, timeout=cfg.launch_timeout_s)
    )
    results["transport"] = in_process_vs_zenoh(trace, results["launch"])
    progress(f"part 5/8: step cost vs horizon N in {list(cfg.horizons)}")
    results["horizon"] = horizon_sweep(params, cfg)
    progress(f"part 6/8: tracking error and latency vs rounds K in {list(cfg.rounds)}")
    results["rounds"] = rounds_sweep(cfg, out, results["launch"])
    progress(
        f"part 7/8: CPU per step of each process; Zenoh CPU per message ({cfg.messages} messages)"
    )
    K = MPCSettings().rounds
    last = results["rounds"].get(K)
    adjacent = last is not None and "reused" not in last  # part 6 ran it last, just now
    results["early_stop"] = early_stop_run(cfg, out, last if adjacent else None)
    results["estimator"] = estimator_run(cfg, out)
    results["cpu"] = {"message_cost": message_cost(cfg.messages), "cores": machine["cores"]}
    solve_us = float(np.mean([c["fast_ms"]["p50"] for c in results["solvers"].values()])) * 1e3
    progress(
        f"part 8/8: the floor: a step's messages with no work, {cfg.floor_steps} steps a row "
        f"(agents spin {solve_us:.0f} us, part 1's solve)"
    )
    results["floor"] = {"solve_us": solve_us, "rows": floor.measure(cfg.floor_steps, solve_us)}

    table = markdown_table(machine, cfg, quick, results)
    plots = write_plots(results, cfg, out)
    short = "smoke" if cfg == SMOKE else "quick"
    conditions = CONDITIONS + (f" ({short}: shorter parts)" if quick else "")
    report = {
        **stamp("speed", argv, conditions, headline(results), results["reference"], machine),
        "mode": "quick" if quick else "full",
        "config": asdict(cfg),
        "settings": {k: v for k, v in asdict(settings).items() if k != "weights"},
        "results": results,
        "table": table,
        "plots": plots,
        "wall_time_s": time.perf_counter() - t_start,
    }
    (out / "speed.json").write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
    return report


def _json_default(o):
    """NumPy scalars and arrays for json.dumps."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.speed", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out",
        default=str(ROOT / "runs" / "bench"),
        help="output directory (speed.json, PNGs, launch runs)",
    )
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument(
        "--quick", action="store_true", help="fewer problems, shorter runs, fewer N and K"
    )
    mode.add_argument(
        "--smoke", action="store_true", help="every part once, as short as it runs (a test)"
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    cfg = SMOKE if args.smoke else QUICK if args.quick else FULL
    report = run_benchmark(cfg, out, args.quick or args.smoke, argv)
    print(report["table"])
    print(
        f"\nwall time {report['wall_time_s']:.0f} s; {out / 'speed.json'}"
        + "".join(f"; {p}" for p in report["plots"])
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
