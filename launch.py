#!/usr/bin/env python3
"""Start a whole run: plant, the five DMPC agents and the recorder, each its own process.

    python launch.py                      # DMPC on the paper's helix, 40 s, lockstep clock
    python launch.py --reference path.csv --duration 60 --out runs/mine

launch.py runs the Zenoh router of the run (``--listen``; any process on another host
joins with ``--connect`` to it), waits until every process has declared its liveliness
token, shows progress while the plant steps the clock, stops everything (SIGINT ->
SIGTERM -> SIGKILL) and writes ``summary.json`` beside the MCAP recording, computed from
the recording alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.bus.admission import Gate
from common.bus.faults import parse_faults
from common.bus.keys import check_robot
from common.bus.messages import EVENT, STATE, MessageError, decode_on_key
from common.bus.node import Node
from common.bus.rejections import RejectionReporter
from common.bus.transport import (
    Inbox,
    add_zenoh_args,
    check_endpoint,
    free_port,
    make_config,
    open_session,
)
from common.control.settings import WEIGHT_SETS, default_mixing
from common.model.params import DT, INITIAL_STATE
from common.process import priority
from common.process.cli import Parser, fraction, int_in, positive_float, run_entry_point
from common.reference.path import check_path, load_path

HERE = Path(__file__).resolve().parent
SUBSYSTEMS = ("surge", "heave", "roll", "pitch", "yaw")
PYTHON = sys.executable


def build_parser() -> Parser:
    ap = Parser(
        prog="launch.py",
        description="Run the transformer inspection robot under distributed MPC: plant, five subsystem agents and an MCAP recorder, as OS processes over Zenoh.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="Also: 'python launch.py study --out DIR' runs the paper's experiments and writes the report; 'python launch.py report RUN.mcap ... --out DIR' draws the paper's figures from recordings.",
    )
    ap.add_argument(
        "--controller",
        choices=["dmpc", "cmpc", "bsc"],
        default="dmpc",
        help="control scheme: distributed MPC (five agents), or a baseline in one process: centralised MPC, backstepping",
    )
    ap.add_argument(
        "--dmpc",
        choices=["paper", "coop"],
        default="coop",
        help="DMPC formulation: the paper's Section 4, or cooperative with several exchange rounds",
    )
    ap.add_argument(
        "--rounds",
        type=int_in(1, 50),
        default=None,
        help="plan exchange rounds per step (default: 3 for coop, 1 for paper)",
    )
    ap.add_argument(
        "--mixing",
        type=fraction,
        default=None,
        help="alpha: new plan = alpha*solution + (1-alpha)*previous (default: min(0.5, 3/N) coop, 1 paper)",
    )
    ap.add_argument(
        "--weights", choices=sorted(WEIGHT_SETS), default="tuned", help="MPC weight set"
    )
    ap.add_argument(
        "--target",
        choices=["feasible", "kinematic"],
        default="feasible",
        help="what the controllers track: a feasible trajectory optimisation of the path, or the paper's kinematic reference",
    )
    ap.add_argument("--solver", choices=["sqp", "ipopt"], default="sqp", help="subproblem solver")
    ap.add_argument(
        "--reference", default="helix", help="'helix' or a CSV file with header t,x,y,z (s, m, NED)"
    )
    ap.add_argument("--duration", type=positive_float, default=40.0, help="simulated time, s")
    ap.add_argument(
        "--horizon", type=int_in(1, 100), default=6, help="prediction horizon N, samples of 0.1 s"
    )
    ap.add_argument(
        "--disturbance",
        choices=["none", "paper"],
        default="none",
        help="the paper's periodic disturbance (body-frame forces)",
    )
    ap.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="lockstep: the plant waits for every plan (deterministic); realtime: the plant ticks every 0.1 s of wall time and covers a late plan with the previous one, shifted",
    )
    ap.add_argument(
        "--deadline",
        type=fraction,
        default=0.8,
        help="realtime: fraction of the period after the state by which plans must be in",
    )
    ap.add_argument("--robot", default="rov0", help="robot name: keys are dmpc/<robot>/...")
    ap.add_argument("--out", default=None, help="run directory (default runs/<timestamp>)")
    ap.add_argument(
        "--plan-timeout",
        type=positive_float,
        default=10.0,
        help="seconds the plant waits for a plan before failing the run",
    )
    ap.add_argument(
        "--startup-timeout",
        type=positive_float,
        default=180.0,
        help="seconds to wait for every process to be ready",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument(
        "--restarts",
        type=int_in(0, 100),
        default=3,
        help="times a controller or the recorder that dies or hangs during the run is restarted before the run fails",
    )
    ap.add_argument(
        "--priorities",
        choices=["on", "off"],
        default="on",
        help="scheduling tiers: the plant, controllers and router first, the recorder next, a (re)started process warming up last (docs/realtime.md); off: all at launch.py's",
    )
    ap.add_argument(
        "--rt-priority",
        type=int_in(1, 99),
        default=None,
        metavar="P",
        help="run the control tier under SCHED_FIFO priority P (needs root or CAP_SYS_NICE; off by default)",
    )
    ap.add_argument(
        "--slow",
        metavar="CONTROLLER:MS:EVERY",
        default=None,
        help="testing aid: CONTROLLER holds back its final plan by MS milliseconds every EVERY-th step",
    )
    add_zenoh_args(ap, mode_default="router")
    return ap


@dataclass
class ProcSpec:
    role: str
    argv: list
    critical: bool = True  #: its failure ends the run (unless it can be restarted)
    restartable: bool = False  #: launch.py restarts it when it dies or hangs (bounded)
    tier: str = (
        "control"  #: its scheduling tier once ready (common.process.priority); it warms up below
    )


@dataclass
class Proc:
    spec: ProcSpec
    popen: subprocess.Popen
    lines: list = field(default_factory=list)


def connect_endpoint(listen: str) -> str:
    """The endpoint a local child connects to, for a listen endpoint (0.0.0.0 -> loopback)."""
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def parse_slow(text: str | None):
    """'yaw:90:10' -> ('yaw', 90.0, 10); None -> None; ValueError on anything else."""
    if not text:
        return None
    parts = text.split(":")
    try:
        name, ms, every = parts[0], float(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        raise ValueError(f"--slow expects CONTROLLER:MS:EVERY, got {text!r}") from None
    if name not in SUBSYSTEMS or not (ms > 0) or every < 1 or len(parts) != 3:
        raise ValueError(
            f"--slow expects CONTROLLER:MS:EVERY with a subsystem, MS > 0, EVERY >= 1, got {text!r}"
        )
    return name, ms, every


def process_specs(cfg, connect: str, mcap: Path) -> list[ProcSpec]:
    zen = ["--connect", connect, "--mode", "client"]
    faults = ["--faults", cfg.faults, "--fault-seed", str(cfg.fault_seed)] if cfg.faults else []
    common = ["--robot", cfg.robot]
    rounds = cfg.rounds or (1 if cfg.dmpc == "paper" else 3)
    mixing = cfg.mixing or default_mixing(cfg.dmpc, cfg.horizon)
    specs = [
        ProcSpec(
            "recorder",
            [PYTHON, "-m", "recorder", "recorder", *common, "--out", str(mcap), *zen],
            restartable=True,
            tier="record",
        )
    ]
    slow = parse_slow(cfg.slow)
    controllers = list(SUBSYSTEMS) if cfg.controller == "dmpc" else [cfg.controller]
    for name in controllers:
        extra = (
            ["--delay-ms", str(slow[1]), "--delay-every", str(slow[2])]
            if slow and slow[0] == name
            else []
        )
        specs.append(
            ProcSpec(
                name,
                [
                    PYTHON,
                    "-m",
                    "agents",
                    name,
                    *common,
                    *extra,
                    "--dmpc",
                    cfg.dmpc,
                    "--rounds",
                    str(rounds),
                    "--mixing",
                    str(mixing),
                    "--horizon",
                    str(cfg.horizon),
                    "--weights",
                    cfg.weights,
                    "--solver",
                    cfg.solver,
                    "--clock",
                    cfg.clock,
                    *faults,
                    *zen,
                ],
                restartable=True,
            )
        )
    specs.append(
        ProcSpec(
            "plant",
            [
                PYTHON,
                "-m",
                "plant",
                "plant",
                *common,
                "--reference",
                cfg.reference,
                "--duration",
                str(cfg.duration),
                "--horizon",
                str(cfg.horizon),
                "--target",
                cfg.target,
                "--disturbance",
                cfg.disturbance,
                "--controllers",
                ",".join(controllers),
                "--clock",
                cfg.clock,
                "--deadline",
                str(cfg.deadline),
                "--plan-timeout",
                str(cfg.plan_timeout),
                "--startup-timeout",
                str(cfg.startup_timeout),
                *faults,
                *zen,
            ],
        )
    )
    return specs


class Supervisor:
    """Starts, watches and stops the processes of one run."""

    def __init__(self, out_dir: Path, tiers: priority.Tiers):
        self.procs: dict[str, Proc] = {}
        self.out_dir = out_dir
        self.tiers = tiers
        self.lock = threading.Lock()

    def start(self, spec: ProcSpec, attempt: int = 0) -> None:
        """Start (attempt 0) or restart (attempt n: its log is appended to) a process: a
        control-tier process in the warm-up tier, told to take the control tier as it
        declares itself ready; the recorder in its own tier."""
        env = dict(os.environ, DMPC_SUPERVISED="1", PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = str(HERE) + os.pathsep + env.get("PYTHONPATH", "")
        env.pop(priority.READY_ENV, None)
        tiers = self.tiers
        warm = spec.tier == "control" and tiers.enabled and tiers.permitted
        if warm:
            env[priority.READY_ENV] = tiers.control.encode()
        log = open(self.out_dir / "logs" / f"{spec.role}.log", "a" if attempt else "w")
        if attempt:
            log.write(f"--- launch.py: restart {attempt} ---\n")
        p = subprocess.Popen(
            spec.argv,
            cwd=HERE,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            text=True,
            bufsize=1,
        )
        if tiers.enabled:  # before it has started a thread of its own: they inherit it
            priority.apply(p.pid, tiers.warmup if warm else getattr(tiers, spec.tier))
            tiers.roles[spec.role] = "warmup, then control" if warm else spec.tier
        proc = Proc(spec, p)
        self.procs[spec.role] = proc
        threading.Thread(target=self._pump, args=(proc, log), daemon=True).start()

    def _pump(self, proc: Proc, log) -> None:
        with log:
            for line in proc.popen.stdout:
                log.write(line)
                log.flush()
                line = line.rstrip("\n")
                proc.lines.append(line)
                del proc.lines[:-50]
                text = line if line.startswith("[") else f"[{proc.spec.role}] {line}"
                with self.lock:
                    print(
                        "\r\033[K" + text if sys.stderr.isatty() else text,
                        file=sys.stderr,
                        flush=True,
                    )

    def failed(self) -> list[tuple[str, int]]:
        """Critical processes that have exited (role, code)."""
        return [
            (r, p.popen.returncode)
            for r, p in self.procs.items()
            if p.popen.poll() is not None and p.spec.critical
        ]

    def wait(self, role: str, timeout: float) -> int | None:
        try:
            return self.procs[role].popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, roles=None, grace: float = 3.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``grace`` seconds."""
        procs = [self.procs[r] for r in (roles or list(self.procs)) if r in self.procs]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [p for p in procs if p.popen.poll() is None]
            if not alive:
                return
            for p in alive:
                try:
                    os.killpg(p.popen.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            for p in alive:
                try:
                    p.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def kill(self, role: str) -> None:
        """SIGKILL a process group at once (a hung process) and reap it."""
        p = self.procs[role].popen
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            pass

    def tail(self, role: str, n: int = 3) -> str:
        lines = [l for l in self.procs[role].lines if l.strip()] if role in self.procs else []
        return " | ".join(lines[-n:])


#: a process still running this long after its liveliness token went is hung (a process
#: that ends normally undeclares its token and exits within a fraction of a second), s
HANG_GRACE_S = 3.0


class Restarter:
    """Bounded restarts of the run's restartable processes (the controllers and the
    recorder). A process that fails (exits non-zero, or is killed) before the plant has
    finished is restarted with the same command line (the recorder into the run's next
    segment, run-<n>.mcap); one whose liveliness token is gone while the process still
    runs ``HANG_GRACE_S`` later (hung: its Zenoh lease expired) is killed first. A clean
    exit (code 0) is not restarted. Each restart is an ``event`` (kind ``restart``) on the
    bus, published once the new process is ready for the recorder, so that the recording
    says so."""

    def __init__(self, sup: Supervisor, node: Node, limit: int, out: Path):
        self.sup, self.node, self.limit, self.out = sup, node, limit, out
        self.count: dict[str, int] = {}
        self.ready: set[str] = set()  # roles seen alive since their last (re)start
        self.pending: dict[str, dict] = {}  # role -> restart event waiting for it to be ready
        self.missing_since: dict[str, float] = {}  # role -> when its token went while it runs
        # restarted roles whose token has not been seen absent since: the token there may
        # still be the dead process's, on its way out, not the new one's
        self.old_token: set[str] = set()
        self.seq = 0  # the newest step seen on the bus (for the events' seq and t)

    def check(self, restart: bool = True) -> str | None:
        """One pass (``restart`` False: only publish the pending events); returns an error
        text when a process is beyond its restarts."""
        alive = self.node.alive()
        for role in self.sup.procs:
            if role not in alive:
                self.old_token.discard(role)
            elif role not in self.old_token:  # the token is this process's, not a dead one's
                self.ready.add(role)
        for role, proc in list(self.sup.procs.items()):
            if not proc.spec.restartable or not restart:
                continue
            code = proc.popen.poll()
            gone = code is None and role in self.ready and role not in alive
            if not gone:
                self.missing_since.pop(role, None)
            if (
                gone
                and time.monotonic() - self.missing_since.setdefault(role, time.monotonic())
                > HANG_GRACE_S
            ):
                reason = "hung (its liveliness token expired)"
                self.sup.kill(role)
            elif code == 0:  # a clean exit: it saw the run's end (or was told to stop)
                continue
            elif code is not None:
                reason = (
                    f"killed by {signal.Signals(-code).name}"
                    if code < 0 and -code in signal.valid_signals()
                    else f"exited with code {code}"
                )
            else:
                continue
            n = self.count.get(role, 0) + 1
            if n > self.limit:
                return f"{role} {reason}; not restarted again: --restarts {self.limit} used up ({self.sup.tail(role)})"
            self.count[role] = n
            spec = proc.spec
            if role == "recorder":  # a new segment: the killed one keeps its flushed chunks
                argv = list(spec.argv)
                argv[argv.index("--out") + 1] = str(self.out / f"run-{n + 1}.mcap")
                spec = dataclasses.replace(spec, argv=argv)
            self.ready.discard(role)
            self.old_token.add(role)
            self.missing_since.pop(role, None)
            self.sup.start(spec, attempt=n)
            with self.sup.lock:
                print(
                    f"[launch] {role} {reason} at step {self.seq}: restarted ({n} of {self.limit})",
                    file=sys.stderr,
                    flush=True,
                )
            self.pending[role] = {
                "role": role,
                "attempt": n,
                "limit": self.limit,
                "reason": reason,
                "step": self.seq,
                "wall_ns": time.time_ns(),
            }
        for role in [r for r in self.pending if r in self.ready and "recorder" in self.ready]:
            d = self.pending.pop(role)
            self.node.event(
                "restart",
                f"{role} {d['reason']} at step {d['step']}; restarted ({d['attempt']} of {d['limit']}), back after {(time.time_ns() - d['wall_ns']) / 1e9:.1f} s",
                "warning",
                self.seq,
                self.seq * DT,
                data=d,
                stderr=False,
            )
        return None

    def flush_events(self, timeout: float = 5.0) -> None:
        """Before the run ends: wait (bounded) for restarted processes to be ready, so that
        their restart events reach the recording."""
        deadline = time.monotonic() + timeout
        while self.pending and time.monotonic() < deadline:
            self.check(restart=False)
            time.sleep(0.05)


class Progress:
    def __init__(self, total: int, quiet: bool):
        self.total = max(total, 1)
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last_pct = -1
        self.t0 = time.monotonic()

    def update(self, k: int, lock: threading.Lock) -> None:
        if self.quiet:
            return
        pct = int(100 * k / self.total)
        if pct == self.last_pct or (not self.tty and pct % 10 and k != self.total):
            return
        self.last_pct = pct
        el = time.monotonic() - self.t0
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        text = f"[launch] [{bar}] {pct:3d}%  step {k}/{self.total}  sim {k * DT:.1f} s  wall {el:.1f} s"
        with lock:
            if self.tty:
                print("\r\033[K" + text, end="", file=sys.stderr, flush=True)
            else:
                print(text, file=sys.stderr, flush=True)


def validate(cfg) -> None:
    check_robot(cfg.robot)
    parse_slow(cfg.slow)
    parse_faults(cfg.faults)
    for ep in cfg.listen + cfg.connect:
        check_endpoint(ep)
    if cfg.zenoh_config and not Path(cfg.zenoh_config).is_file():
        raise ValueError(f"Zenoh config file not found: {cfg.zenoh_config}")
    path = load_path(cfg.reference)
    check_path(path, INITIAL_STATE[:3], cfg.duration)
    if cfg.rt_priority and cfg.priorities == "off":
        raise ValueError("--rt-priority needs --priorities on")
    if cfg.duration < 10 * DT:
        raise ValueError(f"duration must be at least {10 * DT:g} s")


def main(cfg) -> int:
    validate(cfg)
    # launch.py takes the control tier before its router's threads start (they inherit it)
    tiers = priority.plan_tiers(cfg.rt_priority, cfg.priorities == "on")
    tiers.roles["launch"] = "control"
    out = Path(cfg.out) if cfg.out else HERE / "runs" / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    if out.exists() and (out / "run.mcap").exists():
        raise ValueError(f"run directory {out} already holds a recording; choose another --out")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    mcap = out / "run.mcap"
    listen = cfg.listen or [f"tcp/127.0.0.1:{free_port()}"]
    conf = make_config(listen, cfg.connect, cfg.zenoh_config, cfg.mode)
    sup = Supervisor(out, tiers)
    interrupted = {"flag": False}

    def on_sigint(signum, frame):
        interrupted["flag"] = True

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)
    steps = int(round(cfg.duration / DT))
    progress = Progress(steps, cfg.quiet)
    outcome = {"error": None, "finished": False}
    t_start = time.monotonic()
    with open_session(conf) as session:
        node = Node(session, cfg.robot, "launch")
        restarter = Restarter(sup, node, cfg.restarts, out)

        # what launch.py (the router's process) decodes is gated and counted like the others
        counts = Inbox()
        gate = Gate(counts.reject)
        reporter = RejectionReporter(
            node, counts.rejections, lambda: (restarter.seq, restarter.seq * DT)
        )

        def decoded(sample, mtype):
            key = str(sample.key_expr)
            if not gate.admit(sample, key):
                return None
            try:
                return decode_on_key(key, sample.payload, mtype)
            except MessageError as exc:
                counts.reject(exc.reason, key)
                return None

        def on_state(sample):
            msg = decoded(sample, STATE)
            if msg is None:
                return
            restarter.seq = max(restarter.seq, msg["seq"])
            progress.update(msg["seq"], sup.lock)

        def on_event(sample):
            msg = decoded(sample, EVENT)
            if msg is None or msg["source"] not in sup.procs:  # not one of this run's processes
                return
            if msg["level"] == "error" and outcome["error"] is None:
                outcome["error"] = f"{msg['source']}: {msg['text']}"
            if msg["source"] == "plant" and msg["kind"] == "finished":
                outcome["finished"] = True
                reporter.close()  # the final counts, while the recorder still records

        try:
            node.subscribe(node.keys.state, on_state)
            node.subscribe(node.keys.event, on_event)
            print(
                f"[launch] run directory {out}; Zenoh router on {', '.join(listen)}",
                file=sys.stderr,
                flush=True,
            )
            print(f"[launch] priorities: {tiers.describe()}", file=sys.stderr, flush=True)
            for spec in process_specs(cfg, connect_endpoint(listen[0]), mcap):
                sup.start(spec)
            roles = set(sup.procs)
            missing = node.wait_alive(
                roles, cfg.startup_timeout, lambda: interrupted["flag"] or bool(sup.failed())
            )
            if not interrupted["flag"] and not sup.failed():
                if missing:
                    outcome["error"] = (
                        f"not ready after {cfg.startup_timeout:g} s: {', '.join(sorted(missing))}"
                    )
                else:
                    print(
                        f"[launch] all {len(roles)} processes ready after {time.monotonic() - t_start:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
            # the run: until the plant exits, something fails, or Ctrl-C
            while outcome["error"] is None and not interrupted["flag"]:
                code = sup.wait("plant", 0.2)
                if code is not None:
                    if code != 0:
                        outcome["error"] = (
                            outcome["error"]
                            or f"plant exited with code {code}: {sup.tail('plant')}"
                        )
                    break
                # after the plant's finished event the others end on their own (code 0);
                # before it, a controller or the recorder that dies or hangs is restarted
                if not outcome["finished"]:
                    outcome["error"] = outcome["error"] or restarter.check()
                bad = [
                    (r, c)
                    for r, c in sup.failed()
                    if r != "plant" and not sup.procs[r].spec.restartable
                ]
                bad += [
                    (r, c)
                    for r, c in sup.failed()
                    if outcome["finished"] and c != 0 and r != "plant"
                ]
                if bad:
                    r, c = bad[0]
                    outcome["error"] = f"{r} exited with code {c}: {sup.tail(r)}"
            if not interrupted["flag"]:
                restarter.flush_events()
            if sys.stderr.isatty() and not cfg.quiet:
                print(file=sys.stderr)
            if outcome["error"] is None and not interrupted["flag"]:
                if sup.wait("recorder", 30.0) is None:
                    outcome["error"] = "recorder did not finish within 30 s of the plant"
        finally:
            # controllers and plant first, the recorder last so that it records their ends
            sup.stop([r for r in sup.procs if r != "recorder"])
            sup.stop(["recorder"], grace=10.0)
            reporter.close()
            node.close()
    rec_code = sup.procs["recorder"].popen.returncode if "recorder" in sup.procs else None
    return finish(
        cfg, out, mcap, sup, outcome, interrupted["flag"], rec_code, time.monotonic() - t_start
    )


def finish(
    cfg,
    out: Path,
    mcap: Path,
    sup: Supervisor,
    outcome: dict,
    interrupted: bool,
    rec_code,
    wall_s: float,
) -> int:
    """Summarise the run from its recording (every segment in ``out``: run.mcap, then the
    run-<n>.mcap of each restarted recorder, each finished or recovered up to its last
    flush), write summary.json, print the table, and return the exit code."""
    from analysis.summary import format_table, summarise
    from common.recording.mcap_io import read_run, run_segments

    summary = None
    if run_segments(out):
        try:
            run = read_run(out)
            records = run.messages(valid_only=True)
            summary = summarise(
                records,
                cfg.controller,
                str(mcap),
                extra={
                    "dmpc": cfg.dmpc if cfg.controller == "dmpc" else None,
                    "clock": cfg.clock,
                    "reference": cfg.reference,
                    "duration_s": cfg.duration,
                    "horizon": cfg.horizon,
                    "disturbance": cfg.disturbance,
                    "wall_time_s": wall_s,
                    "interrupted": interrupted,
                    "priorities": sup.tiers.summary(),
                    "error": outcome["error"],
                    **recording_fields(run, records),
                },
            )
            (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            print(format_table(summary), file=sys.stdout, flush=True)
            if len(run.segments) > 1 or not run.finished:
                print(
                    "recording segments  "
                    + "; ".join(
                        f"{Path(s.path).name}: {'finished' if s.finished else 'unfinished (recovered)'}, {s.messages} messages"
                        for s in run.segments
                    ),
                    flush=True,
                )
            print(f"summary: {out / 'summary.json'}", flush=True)
        except Exception as exc:  # a broken recording must not hide the run's outcome
            print(f"launch.py: could not summarise {mcap}: {exc}", file=sys.stderr)
    else:
        print(f"launch.py: no recording in {out}: no summary", file=sys.stderr)
    if interrupted:
        print("launch.py: interrupted; every process stopped", file=sys.stderr)
        return 130
    if outcome["error"]:
        print(f"launch.py: error: {outcome['error']}", file=sys.stderr)
        return 1
    if rec_code not in (0, None):
        print(f"launch.py: error: recorder exited with code {rec_code}", file=sys.stderr)
        return 1
    return 0


def recording_fields(run, records) -> dict:
    """The summary's account of the recording it was computed from (part of ``finish``):
    ``recording_segments`` [{path, finished, messages}], ``recording_finished`` (every
    segment finished by its recorder) and ``recording_gaps``: the ranges [first, last] of
    step numbers with no recorded state between the first and the last recorded one
    (what a killed recorder lost before its successor started). ``records``: the run's
    valid messages."""
    seqs = sorted({m.data["seq"] for m in records if m.topic.endswith("/state")})
    gaps = [[a + 1, b - 1] for a, b in zip(seqs, seqs[1:]) if b > a + 1]
    return {
        "recording_segments": [s.as_dict() for s in run.segments],
        "recording_finished": run.finished,
        "recording_gaps": gaps,
    }


STUDY = [  # the paper's experiments: (controller, disturbance, horizon)
    ("dmpc", "none", 6),
    ("cmpc", "none", 6),
    ("bsc", "none", 6),
    ("dmpc", "paper", 6),
    ("cmpc", "paper", 6),
    ("bsc", "paper", 6),
    ("dmpc", "none", 1),
    ("dmpc", "none", 3),
    ("dmpc", "none", 10),
]


def build_study_parser() -> Parser:
    ap = Parser(
        prog="launch.py study",
        description="Run the paper's experiments ({DMPC, CMPC, BSC} x {no disturbance, the paper's}, DMPC with N in {1, 3, 6, 10}), each a recorded run, then write the report from the recordings.",
    )
    ap.add_argument("study", choices=["study"])
    ap.add_argument("--out", default=None, help="study directory (default runs/study-<timestamp>)")
    ap.add_argument(
        "--duration", type=positive_float, default=40.0, help="simulated time of each run, s"
    )
    return ap


def study(cfg) -> int:
    out = (
        Path(cfg.out)
        if cfg.out
        else HERE / "runs" / ("study-" + _dt.datetime.now().strftime("%Y%m%d-%H%M%S"))
    )
    out.mkdir(parents=True, exist_ok=True)
    mcaps, t0 = [], time.monotonic()
    for i, (ctrl, dist, N) in enumerate(STUDY, 1):
        name = f"{ctrl}-{dist}-N{N}"
        run_dir = out / name
        print(f"[study] {i}/{len(STUDY)} {name} ... ", end="", file=sys.stderr, flush=True)
        if (run_dir / "run.mcap").exists():
            print("recorded already, kept", file=sys.stderr, flush=True)
        else:
            cmd = [
                PYTHON,
                str(HERE / "launch.py"),
                "--controller",
                ctrl,
                "--disturbance",
                dist,
                "--horizon",
                str(N),
                "--duration",
                str(cfg.duration),
                "--out",
                str(run_dir),
                "--quiet",
            ]
            proc = subprocess.run(
                cmd, cwd=HERE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
            )
            last = [l for l in proc.stderr.splitlines() if l.startswith("launch.py:")]
            print(
                (
                    "ok"
                    if proc.returncode == 0
                    else f"exit {proc.returncode}: {last[-1] if last else ''}"
                )
                + f"  ({time.monotonic() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
            if proc.returncode == 2:  # bad input: nothing ran
                return 2
        if (run_dir / "run.mcap").exists():
            mcaps.append(str(run_dir / "run.mcap"))
    from analysis.report import write_report

    report = write_report(mcaps, out / "report")
    print(f"report: {report}", flush=True)
    return 0


def build_report_parser() -> Parser:
    ap = Parser(
        prog="launch.py report",
        description="Draw the paper's figures (3-8) and Table 2 from MCAP recordings alone, with report.md. Each RUN is one run: a run directory (all its segments: run.mcap, run-2.mcap, ...) or an MCAP file X.mcap (read with the X-<n>.mcap beside it); a segment whose recorder was killed is read up to its last flushed chunk.",
    )
    ap.add_argument("report", choices=["report"])
    ap.add_argument(
        "mcaps", nargs="+", metavar="RUN", help="run directory or MCAP file (finished or not)"
    )
    ap.add_argument("--out", required=True, help="directory for the figures and report.md")
    return ap


def report(cfg) -> int:
    from common.recording.mcap_io import run_segments

    priority.lower_to(priority.BACKGROUND_NICE)  # never the running controllers' CPU
    from analysis.report import write_report

    for m in cfg.mcaps:
        if not run_segments(m):
            raise ValueError(f"recording not found: {m}")
    print(f"report: {write_report(cfg.mcaps, cfg.out)}", flush=True)
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["study"]:
        run_entry_point("launch.py study", build_study_parser(), study)
    elif sys.argv[1:2] == ["report"]:
        run_entry_point("launch.py report", build_report_parser(), report)
    else:
        run_entry_point("launch.py", build_parser(), main)
