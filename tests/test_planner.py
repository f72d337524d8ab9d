"""The online planner's windows (common.reference.windows), in process: how they join, how
they compare with one optimisation of the whole run, a failed window, a replan."""

from __future__ import annotations

import numpy as np
import pytest
from background import scenario

from common.model.dynamics import discrete_dynamics
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.reference.path import HelixPath
from common.reference.run import build_run_reference, planned_target
from common.reference.windows import Planner, continuity

P = RobotParams()
N = 6


@pytest.fixture(scope="module")
def helix40():
    samples = 400 + N
    return planned_target(P, HelixPath(), INITIAL_STATE, DT, samples, N, "feasible")


def test_windows_join_continuously_in_state_and_input(helix40):
    *_, windows = helix40
    assert len(windows) >= 4 and all(w.ok for w in windows)
    for prev, nxt in zip(windows, windows[1:], strict=False):
        assert nxt.k0 == prev.k0 + 100
        dx, du = continuity(prev, nxt)
        assert dx == 0.0  # the next window starts in the previous one's state
        # its first input steps from the previous one's by a thousandth of the limits at
        # most (measured 3e-4 N m; a thruster's step in one sample can be the limit)
        assert np.all(np.abs(du) <= 1e-3 * np.asarray(P.tau_max)), du


def test_the_windows_track_the_path_as_closely_as_one_optimisation_of_the_whole_run(
    helix40, tmp_path
):
    """Over the first 20 s (two windows and the start of a third; one optimisation of the
    whole 40 s takes twice as long as of 20 s and compares alike: 1.9e-4 m against
    4.4e-4 m RMS from 10 s, 2026-12-21)."""
    K = 200  # the samples compared: 20 s
    x, u, eta, nu = (a[: K + N + 1] for a in helix40[:4])
    whole = build_run_reference(
        P, HelixPath(), INITIAL_STATE, DT, K * DT, N, "feasible", tmp_path, windowed=False
    )
    late = whole.t >= 10
    dev_w = np.linalg.norm(x[:, :3] - whole.eta_ref[:, :3], axis=1)[late]
    dev_o = np.linalg.norm(whole.x_target[:, :3] - whole.eta_ref[:, :3], axis=1)[late]
    rms_w, rms_o = np.sqrt(np.mean(dev_w**2)), np.sqrt(np.mean(dev_o**2))
    print(f"target vs path RMS t >= 10 s: windows {rms_w:.2e} m, whole run {rms_o:.2e} m")
    # measured 1.93e-4 m against 6.9e-4 m (the whole run's target strays at its end), the
    # windows' largest 1.94e-4 m (2026-12-21)
    assert rms_w <= rms_o
    assert dev_w.max() < 5e-4
    # the user's reference is the same, its heading continuous across the windows
    assert np.allclose(eta, whole.eta_ref) and np.allclose(nu, whole.nu_ref)
    # and the target obeys the model between its samples as closely as the whole run's
    # (both collocated; against RK4 steps: 2.9e-3 at most, in the start-up)
    F = discrete_dynamics(P, DT, 4)

    def defect(x, u):
        return max(np.abs(np.asarray(F(x[k], u[k])).ravel() - x[k + 1]).max() for k in range(K))

    assert defect(x, u) <= 1.1 * defect(whole.x_target, whole.u_target)


def test_a_window_the_solver_does_not_finish_falls_back_to_a_feasible_continuation():
    """IPOPT given 3 iterations does not solve the second window: the best continuation
    (the previous solution's inputs from the window's state, integrated by the model) is
    used, says so, only its first second is kept, and the next window, from there, plans
    normally again."""
    good = Planner(P, HelixPath(), DT, N)
    first = good.first(INITIAL_STATE)
    bad = Planner(P, HelixPath(), DT, N, max_iter=3)
    bad.kept, bad._solution, bad.count = good.kept, good._solution, good.count
    w = bad.ahead()
    assert w.status.startswith("fallback(") and not w.ok
    assert np.array_equal(w.x[0], first.x[100])  # it starts where the target is
    F = discrete_dynamics(P, DT, 4)
    for k in range(len(w.u)):
        assert np.allclose(np.asarray(F(w.x[k], w.u[k])).ravel(), w.x[k + 1], atol=1e-9)
    # it continues the previous window's inputs
    assert np.allclose(w.u[:60], good._solution[2][100:160])
    good.kept, good._solution, good.count = bad.kept, bad._solution, bad.count
    nxt = good.ahead()  # tried again a second later, not ten
    assert nxt.ok and nxt.k0 == 110


def test_iterations_bound_a_window_and_only_the_realtime_planner_adds_time_limits():
    """A window's optimisation stops at its iterations: a Planner (tests, the in-process
    loop) and the lockstep planner process's have no time limit, so a busy machine cannot
    cut one short; only the realtime planner process gives IPOPT WINDOW_CPU_S of processor
    time and WINDOW_WALL_S of wall time. A limit given is IPOPT's own: a tiny one of either
    kind cuts the first window short."""
    import inspect

    from common.config import RunConfig
    from common.reference.windows import WINDOW_CPU_S, WINDOW_WALL_S, WindowProblem
    from planner.process import make_planner

    for cls in (Planner, WindowProblem):
        for limit in ("wall_s", "cpu_s"):
            assert inspect.signature(cls).parameters[limit].default is None, (cls, limit)
    lockstep = make_planner(RunConfig()).problem
    assert lockstep.wall_s is None and lockstep.cpu_s is None
    realtime = make_planner(RunConfig(clock="realtime")).problem
    assert (realtime.cpu_s, realtime.wall_s) == (WINDOW_CPU_S, WINDOW_WALL_S)
    assert WINDOW_WALL_S > WINDOW_CPU_S  # a busy machine gets the same work, later
    cut = Planner(P, HelixPath(), DT, N, wall_s=1e-3).first(INITIAL_STATE)
    assert cut.status.startswith("fallback(Maximum_WallTime_Exceeded"), cut.status
    cut = Planner(P, HelixPath(), DT, N, cpu_s=1e-3).first(INITIAL_STATE)
    assert cut.status.startswith("fallback(Maximum_CpuTime_Exceeded"), cut.status


def test_a_cached_window_solver_solves_as_the_built_one_and_a_bad_file_is_rebuilt(tmp_path):
    """The planner keeps its built window solver (``cached_nlpsol``): loaded back, it gives
    the same windows bit for bit. Another problem or other options get a file of their
    own; a file that does not load is built again and replaced."""
    import casadi as ca

    from common.reference.feasible import cached_nlpsol

    built, loaded = (
        Planner(P, HelixPath(), DT, N, cache_dir=tmp_path / "w").first(INITIAL_STATE)
        for _ in range(2)
    )  # the first builds and keeps it, the second loads it
    assert len(list((tmp_path / "w").glob("window-*.casadi"))) == 1
    assert np.array_equal(loaded.x, built.x) and np.array_equal(loaded.u, built.u)
    x, p = ca.MX.sym("x", 2), ca.MX.sym("p")
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}

    def solve(a: float, o=opts) -> float:
        nlp = {"x": x, "p": p, "f": ca.sumsqr(x - a * p), "g": x[0] + x[1]}
        sol = cached_nlpsol("toy", nlp, o, tmp_path)(x0=0, p=1.0, lbg=0, ubg=1)
        return float(sol["x"][0])

    assert solve(0.25) == pytest.approx(0.25) and solve(0.25) == pytest.approx(0.25)
    assert solve(0.4) == pytest.approx(0.4)  # another problem, not the old one's file
    solve(0.4, {**opts, "ipopt.max_iter": 50})
    files = sorted(tmp_path.glob("toy-*.casadi"))
    assert len(files) == 3
    for f in files:
        f.write_text("not a solver")
    assert solve(0.25) == pytest.approx(0.25)
    assert sum(f.read_text() != "not a solver" for f in files) == 1
    assert not list(tmp_path.glob(".*.part"))


def test_a_replan_starts_from_the_given_state_and_rejoins_the_path():
    planner = Planner(P, HelixPath(), DT, N)
    planner.first(INITIAL_STATE)
    planner.ahead()
    k0 = 150
    x = planner.last.x[k0 - planner.last.k0].copy()
    x[:3] += [0.3, -0.2, 0.1]  # 37 cm off, e.g. after an outage
    w = planner.replan(k0, x)
    assert w.ok and w.reason == "replan" and w.k0 == k0
    assert np.array_equal(w.x[0], x)
    dev = w.deviation()
    assert dev[0] == pytest.approx(np.linalg.norm([0.3, -0.2, 0.1]), abs=0.01)
    # back on the path within the ramp (5 s) and a little more: measured 0.0196 cm at most
    # from then on (2026-12-21)
    assert dev[70:].max() < 0.0004, dev[70:].max()


def test_a_replan_that_resumes_the_path_joins_it_where_the_robot_stopped():
    """A robot stopped on the path and held 4 s while the target ran on (it drifts 0.5 m
    on as the hold brakes it: sway is not actuated): the replan from it with the path
    resumed at its nearest point (``nearest_time``) follows the path from that point's
    time and joins it within the ramp; without the resume the replan has to catch the
    target up, over twice as far, and has not joined it 7 s later. A replan that does not
    succeed leaves the path's clock as it was."""
    from plant.core import held_course

    planner = Planner(P, HelixPath(), DT, N)
    planner.first(INITIAL_STATE)
    planner.ahead()
    stop, k0 = 100, 140  # held from step 100; the replan from step 140
    x = planner.target_at(stop).copy()
    x[:3] += [0.05, -0.05, 0.0]
    x = held_course(P, x, k0 - stop, DT)  # the hold brings it to rest, level
    assert np.abs(x[6:]).max() < 0.15 and np.abs(x[3:5]).max() < 0.05
    t = planner.nearest_time(k0, x[:3], (k0 - stop) * DT + 2.0)
    # the point where the robot stopped, within its drift during the stop, behind k0's
    assert stop * DT - 0.5 <= t <= stop * DT + 1.5, t
    assert planner.nearest_time(k0, x[:3], 0.0) == pytest.approx(k0 * DT)  # no look back
    resumed = Planner(P, HelixPath(), DT, N)
    resumed.kept, resumed._solution, resumed.count = list(planner.kept), planner._solution, 2
    w = resumed.replan(k0, x, resume_s=t)
    chased = planner.replan(k0, x)
    assert w.ok and chased.ok and w.k0 == chased.k0 == k0
    # its user's reference is the path from time t on; the chase's, from k0's time
    ref = HelixPath().position(t + DT * np.arange(len(w.x)))
    assert np.abs(w.eta_ref[:, :3] - ref).max() < 1e-9
    # measured 2026-12-21: joins 41 and 108 cm long; 0.07 cm and 3.7 cm off 7 s on
    assert w.deviation()[0] < 0.5 * chased.deviation()[0], (w.deviation()[0], chased.deviation()[0])
    assert w.deviation()[70:].max() < 0.001, w.deviation()[70:].max()
    assert chased.deviation()[70:].max() > 0.01
    # a replan that does not succeed leaves the path's clock as it was
    cut = Planner(P, HelixPath(), DT, N, max_iter=2)
    cut.kept, cut._solution, cut.count = list(planner.kept), planner._solution, 2
    segments = list(cut.segments)
    assert cut.replan(k0, x, resume_s=t) is None and cut.segments == segments


def test_a_replan_cut_short_is_tried_again_from_where_it_stopped():
    """A replan IPOPT could not finish (here its iteration cap, deterministic; in the
    planner process its wall limit on a loaded machine) is not sent; the next attempt,
    a second later from the robot's state, starts from the unfinished one's last iterate
    and finishes, where attempts that each start over never do."""
    base = Planner(P, HelixPath(), DT, N)
    base.first(INITIAL_STATE)
    base.ahead()
    base.ahead()
    x = base.target_at(120).copy()
    x[:3] += [0.4, -0.2, 0.15]  # 48 cm off, at rest: a robot held through an outage
    x[6:] = 0.0

    def attempts(go_on: bool) -> tuple[int, object]:
        p = Planner(P, HelixPath(), DT, N, max_iter=30)  # 46 needed from k0 = 120
        p.kept, p._solution, p.count = list(base.kept), base._solution, base.count
        for a in range(1, 5):
            if not go_on:
                p._unfinished = None
            w = p.replan(110 + 10 * a, x)
            if w is not None:
                return a, w
        return a, None

    a, w = attempts(go_on=True)
    assert a == 2 and w.ok and np.array_equal(w.x[0], x), (a, w and w.status)
    a, w = attempts(go_on=False)
    assert w is None


# -- across processes: a new path mid-run -------------------------------------------------
def _inner_helix_csv(path, t0: float, t_len: float = 45.0) -> None:
    """The helix's own motion on a radius of 0.4 m instead of 0.5 (its phase and depth
    those of time ``t0 + t``, t from the request's receipt): a new path 10 cm inside the
    old one wherever the robot is when it is joined."""
    t = np.arange(0.0, t_len + 1e-9, 0.1)
    a = 0.5 * (t0 + t)
    rows = np.stack([t, 0.4 * np.cos(a), 0.4 * np.sin(a), 0.1 * (t0 + t)], 1)
    lines = ["t,x,y,z"] + [",".join(f"{v:.6f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def send_paths_at_8_and_12_s(run) -> None:
    """The driver of the ``path`` run: at t = 8 s (on the path since 3.4 s) two requests
    the planner must reject, at t = 12 s ``launch.py goto`` with a new path (realtime: wall
    time is run time)."""
    import math
    import subprocess
    import sys
    import time

    import zenoh
    from e2e import ROOT

    from common.bus.keys import Keys
    from common.bus.messages import PATH_REQUEST
    from common.bus.transport import make_config

    csv = run.tmp / "inner.csv"
    assert run.ready(), run.stderr()[-2000:]
    t_ready = time.monotonic()
    time.sleep(8.0)
    endpoint = f"tcp/127.0.0.1:{run.port}"
    bad = {
        "seq": 7,
        "t": 0.0,
        "points": [[0, 0, 0, 1], [0.1, 0, 0, 1], [0.1, 0, 0, 1], [0.2, 0, 0, 1]],
    }
    # and one it could follow but the robot cannot fly: r = 0.3 m at 0.3 m/s
    t = [0.1 * i for i in range(200)]
    fast = {
        "seq": 6,
        "t": 0.0,
        "points": [[v, 0.3 * math.cos(v), 0.3 * math.sin(v), 2.0] for v in t],
    }
    with zenoh.open(make_config(connect=[endpoint], mode="client")) as s:
        s.put(Keys().path_request, PATH_REQUEST.encode(bad))
        s.put(Keys().path_request, PATH_REQUEST.encode(fast))
    time.sleep(4.0)
    # its phase that of the run's time when it arrives (goto starts in about a second)
    _inner_helix_csv(csv, time.monotonic() - t_ready + 1.0)
    goto = subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), "goto", str(csv), "--connect", endpoint,
         "--request-id", "8"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    run.data.update(csv=csv, goto=goto)


scenario(
    "path",
    ["--duration", "46", "--clock", "realtime"],
    send_paths_at_8_and_12_s,
    users=("test_a_path_requested_mid_run_is_flown_and_a_bad_one_changes_nothing",),
    # beside another realtime run and a CPU hog its windows ran out of wall time (IPOPT's
    # limit on the wall clock) and the target fell behind the plant: alone, as the others
    exclusive=True,
)


@pytest.mark.realtime  # on the wall clock, so that t = 12 s is when the request goes
def test_a_path_requested_mid_run_is_flown_and_a_bad_one_changes_nothing(background):
    """A 46 s realtime run: at t = 8 s two requests it cannot follow (time not increasing;
    a circle too tight for the thrusters) are rejected (bad_path) and change nothing; at
    t = 12 s ``launch.py goto`` sends a new path (a helix 10 cm inside, its phase that of
    t = 12 s: about 1 m from where the target is when it is joined, 8 s later). The
    planner reaches it by a transfer and starts its clock there: the plant's eta_ref
    leaves the helix at the join, runs smoothly to the path's start and follows the path
    from the step the answer names; the robot keeps level and close to it all along."""
    import json
    import re

    from common.recording.mcap_io import read_recording

    run = background["path"].result()
    assert run.returncode == 0, run.stderr()[-3000:]
    assert run.left == []
    goto, csv = run.data["goto"], run.data["csv"]
    assert goto.returncode == 0, goto.stdout + goto.stderr
    assert "transfer from the target" in goto.stdout, goto.stdout
    by = read_recording(str(run.out / "run.mcap")).by_topic()
    events = [e.data for e in by["dmpc/rov0/event/planner"]]
    rejected = [e for e in events if e["kind"] == "path_rejected"]
    accepted = [e for e in events if e["kind"] == "path_accepted"]
    assert sorted(e["data"]["request"] for e in rejected) == [6, 7]
    assert all(e["data"]["reason"] == "bad_path" for e in rejected)
    too_fast = next(e for e in rejected if e["data"]["request"] == 6)
    ratio = float(re.search(r"asks for ([0-9.]+) times the horizontal", too_fast["text"])[1])
    assert 1.15 < ratio < 1.25, too_fast["text"]  # the helix of the same size: 1.205
    summary = json.loads((run.out / "summary.json").read_text())
    assert summary["planner"]["path_requests"] == {"accepted": 1, "rejected": 2}
    assert len(accepted) == 1 and accepted[0]["data"]["request"] == 8
    answer = accepted[0]["data"]
    k0, begin = answer["from_step"], answer["begins_step"]
    # joined as far ahead of the plant as a window may take to plan, its wall-time cap
    # (after goto's start-up, about 2 s, and a window ahead first if the target ends sooner)
    from common.reference.windows import WINDOW_WALL_S

    assert 120 + WINDOW_WALL_S / DT <= k0 <= 300, k0
    # the start out of reach: a transfer of the time the answer says, the clock from its end
    assert 0.5 <= answer["start_gap_m"] <= 2.0 and answer["clock"] == "joined", answer
    assert begin - k0 == round(answer["transfer_s"] / DT) and answer["transfer_s"] >= 4.0
    assert begin * DT <= 40.0, answer  # (6 s of the path flown at least)
    truth = sorted((e.data for e in by["dmpc/rov0/truth"]), key=lambda d: d["seq"])
    helix = HelixPath()
    t = np.array([d["t"] for d in truth])
    ref = np.array([d["eta_ref"][:3] for d in truth])
    pose = np.array([d["eta"] for d in truth])
    # eta_ref is the helix until the join (the bad requests changed nothing), leaves it
    # there (or, if the window came after the plant passed k0, realtime does not wait,
    # within a second), without a jump, and is the new path from its begin on
    left = ~np.isclose(np.linalg.norm(ref - helix.position(t), axis=1), 0.0, atol=1e-9)
    switch = int(np.argmax(left))
    print(f"\njoined at step {k0}, the plant switched at step {int(round(t[switch] / DT))}, "
          f"the path begins at step {begin} ({answer['start_gap_m']:.2f} m off)")  # fmt: skip
    assert k0 * DT - 1e-9 <= t[switch] <= k0 * DT + 1.0 + 1e-9 and left[switch:].all()
    jumps = np.linalg.norm(np.diff(ref[switch:], axis=0), axis=1) / np.diff(t[switch:])
    assert jumps.max() < 1.05 * 0.3, jumps.max()  # within the transfer's 0.2 m/s (the helix 0.27)
    rows = np.loadtxt(csv, delimiter=",", skiprows=1)
    t_new = t - begin * DT
    new = np.stack([np.interp(t_new, rows[:, 0], rows[:, i]) for i in (1, 2, 3)], axis=1)
    on = t >= begin * DT - 1e-9
    assert on.sum() >= 60 and np.all(np.linalg.norm(ref[on] - new[on], axis=1) < 1e-3)
    err = np.linalg.norm(pose[:, :3] - ref, axis=1)
    transfer = (t >= k0 * DT) & ~on
    settled = t >= begin * DT + 2.0
    print(f"robot off its reference: at most {100 * err[transfer].max():.2f} cm in the "
          f"transfer, {100 * err[settled].max():.2f} cm on the path from 2 s after its begin; "
          f"|roll| <= {abs(pose[50:, 3]).max():.2f}, |pitch| <= {abs(pose[50:, 4]).max():.2f} rad "
          f"after 5 s")  # fmt: skip
    # measured 0.30 cm and 0.02 cm, |roll| 0.37 and |pitch| 0.67 rad (the start's, on
    # the helix; 2026-12-24, 1.14 m off): joined at once, its clock running, such a path
    # banked the target to the 1.25 rad bound
    assert err[transfer].max() < 0.01 and err[settled].max() < 0.001
    assert abs(pose[50:, 3]).max() < 0.6 and abs(pose[50:, 4]).max() < 0.8


# -- the plant's book of windows ------------------------------------------------------------
def _msg(index: int, k0: int, n: int = 10, level: float = 0.0) -> dict:
    return {
        "window": index, "seq": k0, "reason": "ahead", "status": "ok", "target": "feasible",
        "x": [[level] * 12] * (n + 1), "u": [[level] * 5] * n,
        "eta_ref": [[level] * 6] * (n + 1), "nu_ref": [[0.0] * 6] * (n + 1),
    }  # fmt: skip


def test_the_plants_book_takes_the_newest_window_and_forgets_the_old_ones():
    from plant.targets import TargetBook

    book = TargetBook(horizon=3)
    assert not book.covers(0)
    assert book.add(_msg(0, 0, level=1.0)) and not book.add(_msg(0, 0, level=9.0))  # a copy
    assert book.covers(7) and not book.covers(8)  # x[k..k+3] within 0..10
    assert book.add(_msg(1, 5, level=2.0))
    x, u, eta, nu, _ = book.window(4)
    assert x[0, 0] == 1.0  # window 1 starts after step 4
    x, u, eta, nu, _ = book.window(6)
    assert x.shape == (4, 12) and u.shape == (3, 5) and x[0, 0] == 2.0 and eta[0] == 2.0
    assert book.add(_msg(2, 3, level=3.0))  # a replan from step 3 supersedes both
    assert book.window(6)[0][0, 0] == 3.0
    book.forget_before(6)
    assert [w.index for w in book.windows] == [2]  # nothing kept that cannot be used again
    # a window past its end: the horizon holds its last sample (the planner is behind)
    x, u, *_ = book.window(13)
    assert x.shape == (4, 12) and np.all(x == 3.0)
    assert np.all(book.window(20)[0] == 3.0) and not book.covers(20)
    with pytest.raises(KeyError):
        TargetBook(horizon=3).window(0)


def test_a_lockstep_plant_waits_for_a_window_the_planner_announced():
    from plant.targets import TargetBook

    book = TargetBook(horizon=3)
    book.add(_msg(0, 0, n=50))
    book.check({"seq": 40, "window": -1})  # the planner's verdicts on the states to step 40
    book.announce(1, 20)  # window 1 from step 20 is being planned
    assert book.ready(19) and not book.ready(20) and book.covers(20)
    book.add(_msg(1, 20, n=50, level=5.0))
    assert book.ready(20) and book.window(20)[0][0, 0] == 5.0
    book.announce(1, 30)  # an announcement of a window already here changes nothing
    assert book.ready(30)


def test_the_force_a_path_asks_for_says_which_paths_cannot_be_flown():
    """The helix asks for 0.65 of the horizontal force the planner may use; the same
    helix at r = 0.3 m and 0.3 m/s for 1.20 of it: it cannot be flown."""
    from common.reference.feasible import thrust_demand

    ok = thrust_demand(P, HelixPath(), 40.0)
    tight = thrust_demand(P, HelixPath(radius=0.3, omega=1.0), 40.0)
    assert ok.worst == pytest.approx(0.653, abs=0.005) and ok.worst < 1
    assert tight.horizontal == pytest.approx(1.205, abs=0.005) and tight.worst > 1
    assert "1.20 times the horizontal force" in tight.text()


def test_a_replan_from_a_robot_banked_beyond_the_bound_is_a_target_not_a_crash():
    """From a state rolled 1.35 rad (beyond the planner's 1.2 rad bound; it happens after
    an outage) the window's bound closes in on the state at 0.5 rad/s instead of making
    the problem infeasible; a replan that does not succeed leaves the target as it was;
    and when no solve helps another window, the hover fallback is still a target within
    the messages' bounds."""
    planner = Planner(P, HelixPath(), DT, N)
    planner.first(INITIAL_STATE)
    x = planner.target_at(50).copy()
    x[3], x[9] = 1.35, 0.8  # banked, and rolling further
    w = planner.replan(50, x)
    assert w.ok, w.status
    assert np.all(np.abs(w.x[:, 3]) <= 1.35 + 1e-6) and np.all(np.abs(w.x[10:, 3]) <= 1.2 + 1e-6)
    bad = Planner(P, HelixPath(), DT, N, max_iter=1)
    bad.kept, bad._solution, bad.count = list(planner.kept), planner._solution, planner.count
    x[9] = 5.0  # spinning: the previous inputs from here run away
    # a replan that does not succeed is not sent: the target stays as it was
    kept = [w.k0 for w in bad.kept]
    assert bad.replan(60, x) is None and [w.k0 for w in bad.kept] == kept
    assert bad.count == planner.count and bad.failed_replans == 1
    # any other window from there: the hover, still a target within the messages' bounds
    w = bad._window(60, x, None, "path")
    assert w.status == "fallback(Maximum_Iterations_Exceeded, hover)", w.status
    assert np.allclose(w.x[1:, :3], x[:3]) and np.all(w.x[1:, 6:] == 0)
    from common.bus.messages import TARGET

    msg = {"seq": w.k0, "t": w.k0 * DT, "window": w.index, "reason": w.reason,
           "status": w.status, "target": "feasible", "kept": 100, "x": w.x.tolist(),
           "u": w.u.tolist(), "eta_ref": w.eta_ref.tolist(), "nu_ref": w.nu_ref.tolist(),
           "solve_ms": 1.0}  # fmt: skip
    TARGET.encode(msg)  # within every bound of the message
