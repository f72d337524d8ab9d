"""A lockstep run does not depend on the machine's load: its own run.toml, run again beside
two CPU hogs (``bench.hog``), applies the same thrust at every step, bit for bit.

Lockstep code bounds its work by iterations, never by seconds: the planner's windows have
no wall-time limit there (only the realtime planner's have, ``WINDOW_WALL_S``), the plant
waits for every plan and every window, the agents for every peer's plan. A wall-clock
limit anywhere on that path would show here as a window cut short under the hogs (a
``fallback(Maximum_WallTime_Exceeded)`` target) and thrusts that differ."""

from __future__ import annotations

import subprocess
import time

from e2e import ROOT, launch_cmd, load_summary

from bench.hog import start_hogs, stop_hogs
from common.bus.transport import free_port
from common.model.params import DT
from common.recording.mcap_io import read_run

#: simulated time of each run, s: the first window (planned before the plant steps), the
#: second (planned on the planner's thread while the plant flies the first) and the
#: re-plans of the third case
DURATION = "8"
HOGS = 2
#: the runs compared: the DMPC under the paper's disturbance (with the estimator, which
#: the default run has not), and backstepping under it, which falls behind its target so
#: far that the planner re-plans from the robot's state (at 1.8 s and 6.8 s): whether and
#: where it does is the planner's verdict on each step's state, which the plant waits for
CASES = {
    "paper-disturbance": ["--disturbance", "paper"],
    "replanning": ["--controller", "bsc", "--disturbance", "paper"],
}


def launch_together(runs: dict, timeout: float = 300.0) -> dict:
    """launch.py for each ``name: (out, args)`` at the same time (the runs load each other
    too, which a lockstep run does not mind); name -> (exit code, its stderr's tail).
    Every launch.py still running on the way out (a timeout, a failure) is killed, its
    processes with it (they die with their launch.py)."""
    procs, errs, ports = {}, {}, set()
    try:
        for name, (out, args) in runs.items():
            out.parent.mkdir(parents=True, exist_ok=True)
            errs[name] = out.parent / f"{out.name}.err"
            port = free_port()
            while port in ports:  # (not yet bound by the launch.py just started)
                port = free_port()
            ports.add(port)
            with open(errs[name], "w") as err:
                procs[name] = subprocess.Popen(
                    launch_cmd(out, port, *args),
                    cwd=ROOT,
                    stdout=subprocess.DEVNULL,
                    stderr=err,
                    text=True,
                )
        deadline = time.monotonic() + timeout
        codes = {n: p.wait(max(1.0, deadline - time.monotonic())) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return {n: (codes[n], errs[n].read_text()[-3000:]) for n in runs}


def recorded(out) -> dict:
    """What the run did at each step, from its recording (every segment): the applied
    thrust (``u_cmd``, the thrusters' ``thrusts``) by step, the target windows, the
    events that say a step was not planned as usual."""
    thrust, windows, events = {}, {}, []
    for m in read_run(out).messages(valid_only=True):
        topic, d = m.topic, m.data
        if topic.endswith("/thrust"):
            thrust.setdefault(d["seq"], (d["u_cmd"], d["thrusts"]))
        elif topic.endswith("/target"):
            # (the first two are sent again until the plant steps: copies, counted apart)
            windows.setdefault(d["window"], (d["seq"], d["reason"], d["status"], d["x"], d["u"]))
        elif "/event/" in topic and d["kind"] in ("stale", "window_failed", "target_late"):
            events.append(f"{d['source']} {d['kind']}: {d['text']}")
    return {
        "thrust": thrust,
        "windows": [(i, *windows[i]) for i in sorted(windows)],
        "events": events,
    }


def check_the_same(name: str, first, second) -> None:
    """Run ``second`` (first's run.toml again) did what ``first`` did: the same settings,
    the same target windows (none cut short), the same thrust at every step, bit for bit."""
    s1, s2 = load_summary(first), load_summary(second)
    assert s2["config"]["clock"] == "lockstep", name
    assert {k: v for k, v in s1["config"].items() if k != "out"} == {
        k: v for k, v in s2["config"].items() if k != "out"
    }, name
    a, b = recorded(first), recorded(second)
    steps = round(float(DURATION) / DT)
    assert s1["steps"] == s2["steps"] == steps, name
    assert sorted(a["thrust"]) == list(range(steps)), f"{name}: the first run misses steps"
    assert sorted(b["thrust"]) == list(range(steps)), f"{name}: the rerun misses steps"
    assert [w[:4] for w in a["windows"]] == [w[:4] for w in b["windows"]], name
    assert not any(w[3].startswith("fallback") for w in a["windows"] + b["windows"]), name
    assert a["windows"] == b["windows"], f"{name}: the target differs"
    assert a["events"] == [] and b["events"] == [], (name, a["events"], b["events"])
    differ = [k for k in range(steps) if a["thrust"][k] != b["thrust"][k]]
    assert not differ, (
        f"{name}: steps {differ[:10]} differ; first at step {differ[0]}: "
        f"{a['thrust'][differ[0]]} against {b['thrust'][differ[0]]}"
    )


def test_lockstep_runs_repeat_bit_for_bit_from_their_run_toml_beside_cpu_hogs(tmp_path):
    """Two 8 s lockstep runs (the DMPC under the paper's disturbance, and so the
    estimator; backstepping under it, re-planned twice), side by side; then each one's own
    run.toml again, side by side, beside two CPU hogs: the same target windows, none cut
    short, no stale plan, and at every step the same applied thrust, bit for bit."""
    firsts = {n: (tmp_path / n / "first", ["--duration", DURATION, *a]) for n, a in CASES.items()}
    for name, (code, err) in launch_together(firsts).items():
        assert code == 0, f"{name}: {err}"
    again = {n: (tmp_path / n / "second", ["--config", str(out / "run.toml")])
             for n, (out, _) in firsts.items()}  # fmt: skip
    hogs = start_hogs(HOGS)
    try:
        done = launch_together(again)
        busy = [h.poll() is None for h in hogs]  # they ran through the reruns
    finally:
        stop_hogs(hogs)
    assert all(busy), "a CPU hog ended before the reruns did"
    for name, (code, err) in done.items():
        assert code == 0, f"{name} (rerun): {err}"
    for name in CASES:
        check_the_same(name, firsts[name][0], again[name][0])
    replans = [w for w in recorded(firsts["replanning"][0])["windows"] if w[2] == "replan"]
    assert len(replans) >= 2, replans


class _Running:
    """A ``Stop`` never set."""

    def __bool__(self) -> bool:
        return False


def _window(index: int, k0: int, n: int = 160) -> dict:
    """A ``target`` message's decoded fields for the plant's book: window ``index`` from
    step k0 over n steps (at rest at the origin)."""
    rows = [[0.0] * 6] * (n + 1)
    return {"window": index, "seq": k0, "x": [[0.0] * 12] * (n + 1), "u": [[0.0] * 5] * n,
            "eta_ref": rows, "nu_ref": rows, "target": "feasible", "reason": "replan",
            "status": "Solve_Succeeded"}  # fmt: skip


def test_a_lockstep_plant_waits_for_a_window_longer_than_the_plan_timeout():
    """A lockstep window has no wall limit, so on a busy machine a replan the planner
    announced can take longer than --plan-timeout: the plant waits for it (up to
    LOCKSTEP_WINDOW_S, the planner's own allowance) instead of going on with the old
    target, which would make the run depend on the planner's speed."""
    import threading
    import time
    from types import SimpleNamespace

    from common.reference.windows import LOCKSTEP_WINDOW_S
    from plant.clock import LockstepClock
    from plant.process import Stepper
    from plant.targets import TargetBook

    book = TargetBook(horizon=6)
    assert book.add(_window(0, 0))
    book.announce(1, 5)  # a replan from step 5 is being planned
    stepper = Stepper.__new__(Stepper)  # only what waiting for the target takes
    stepper.cfg, stepper.targets, stepper.stop = SimpleNamespace(plan_timeout=0.3), book, _Running()
    stepper.clock = LockstepClock(None, stepper.stop, 0.3)
    assert stepper.target_timeout == LOCKSTEP_WINDOW_S
    assert not stepper.wait_target(1, 0.0)  # the planner has not checked step 0's state
    book.check({"seq": 4, "window": -1})  # it has checked the states up to step 4's
    assert stepper.wait_target(4, 0.0)  # before the announced window: the old one
    assert not stepper.wait_target(5, 0.0)  # the announced one is still to come
    late = threading.Timer(1.0, lambda: book.add(_window(1, 5)))
    t0 = time.monotonic()
    late.start()
    try:
        assert stepper.wait_target(5, stepper.target_timeout)
    finally:
        late.cancel()
    assert time.monotonic() - t0 >= 0.9 and book.window(5)[0].shape == (7, 12)
    assert [w.index for w in book.windows] == [0, 1]
    book.check({"seq": 9, "window": 2})  # a replan from step 10: the verdict announces it
    assert stepper.wait_target(9, 0.0) and not stepper.wait_target(10, 0.0)
    assert book.add(_window(2, 10))
    assert stepper.wait_target(10, 0.0) and not stepper.wait_target(11, 0.0)


def test_every_target_kind_gets_a_verdict_on_every_state_in_lockstep(tmp_path):
    """The kinematic target (no optimisation: the planner has no wall limit to tell it
    from a lockstep run) answers every state too: 3 s lockstep, the paper's scheme on it,
    completes with one ``target_check`` per step, and every window a verdict announces (a
    replan) comes from the step after it."""
    from e2e import run_launch

    out = tmp_path / "kinematic"
    proc, _ = run_launch(
        out, "--duration", "3", "--dmpc", "paper", "--weights", "paper", "--target", "kinematic"
    )  # (the paper's weights: the compiled code of the in-process paper tests)
    assert proc.returncode == 0, proc.stderr[-3000:]
    messages = list(read_run(out).messages(valid_only=True))
    checks = [m.data for m in messages if m.topic.endswith("/target_check")]
    windows = {m.data["window"]: m.data["seq"] for m in messages if m.topic.endswith("/target")}
    steps = round(3 / DT)
    assert [c["seq"] for c in checks] == list(range(steps)), [c["seq"] for c in checks][:10]
    for c in checks:
        assert c["window"] == -1 or windows.get(c["window"]) == c["seq"] + 1, (c, windows)
