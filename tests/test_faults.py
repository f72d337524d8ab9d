"""Faults: the plant's safe hold, supervision and restarts, message faults on the bus.
In-process checks of the cores first, then real processes over Zenoh."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from background import scenario
from e2e import ONCE_ON_PATH_MAX_M, agent_pid, load_summary, path_errors, wait_for

from agents.rounds import READMIT_EVERY, readmission_due
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.process import priority
from common.recording.mcap_io import read_run
from common.reference.path import HelixPath
from plant.core import PlantSimulator, SafeHold

P = RobotParams()
#: the runs below are on the wall clock, beside a CPU hog in the README's test command;
#: the in-process tests are not (they need no slot beside the runs)
realtime = pytest.mark.realtime


def test_safe_hold_levels_the_robot_and_holds_depth_and_heading():
    """From a moving, tilted, turning robot the safe hold alone brings it to rest level at
    the depth and heading it was engaged at, never beyond the limits."""
    x = np.array(INITIAL_STATE, dtype=float)
    x[2], x[3], x[4], x[5] = 0.4, 0.25, -0.15, 0.5  # depth, roll, pitch, heading
    x[6], x[8], x[11] = 0.3, 0.1, 0.3  # surge, heave and yaw rates
    sim = PlantSimulator(P, x, DT)
    hold = SafeHold(P)
    hold.engage(x)
    umax = np.asarray(P.tau_max)
    for k in range(300):
        u = hold.inputs(sim.x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= umax + 1e-12)
        sim.step(u, k * DT)
    eta, nu = sim.x[:6], sim.x[6:]
    assert abs(eta[2] - 0.4) < 0.01  # depth held
    assert abs(eta[3]) < 0.01 and abs(eta[4]) < 0.01  # level
    assert abs(eta[5] - 0.5) < 0.02  # heading held
    assert np.all(np.abs(nu) < 0.01)  # at rest


def test_a_held_axis_follows_the_target_while_others_plan_and_holds_when_none_does():
    """SafeHold.follow alone, on all five inputs, keeps the robot on the helix's feasible
    target for 25 s (ideal model and state; measured 0.30 cm at most); Coverage uses it for
    a held controller while another still plans, and holds the pose when none does."""
    from common.config import RunConfig
    from planner.process import make_planner
    from plant.core import Coverage

    planner = make_planner(RunConfig())  # lockstep: no wall limit on its windows
    planner.first(INITIAL_STATE)
    while planner.last.end < 251:
        planner.ahead()
    X = np.array([planner.target_at(k) for k in range(251)])
    U = np.array([(w := planner.covering(k)).u[k - w.k0] for k in range(250)])
    sim, hold = PlantSimulator(P, X[0], DT), SafeHold(P)
    hold.engage(X[0])
    worst = 0.0
    for k in range(250):
        sim.step(hold.follow(sim.x, X[k], U[k]), k * DT)
        worst = max(worst, float(np.linalg.norm(sim.x[:3] - X[k + 1, :3])))
    assert worst <= 0.006, worst

    cover = Coverage(P, {"heave": [1], "pitch": [3]})
    x = X[40] + np.r_[0, 0, 0.05, 0, 0.1, 0, np.zeros(6)]  # off the target's depth, pitch
    u5, out = cover.command(40, x, {"heave": [1.0] * 6, "pitch": None}, (X[40], U[40]))
    assert out == ["pitch"] and u5[3] == pytest.approx(hold.follow(x, X[40], U[40])[3])
    cover = Coverage(P, {"heave": [1], "pitch": [3]})
    u5, out = cover.command(40, x, {"heave": None, "pitch": None}, (X[40], U[40]))
    held = SafeHold(P)
    held.engage(x)
    assert out == ["heave", "pitch"] and u5[3] == pytest.approx(held.inputs(x)[3])
    # a target further off than FOLLOW_GAP_M (it ran on while the robot was held) is not
    # chased: the held axis holds its pose though another controller plans
    from plant.core import FOLLOW_GAP_M

    for gap, follows in ((FOLLOW_GAP_M - 0.01, True), (FOLLOW_GAP_M + 0.01, False)):
        far = X[40] + np.r_[gap, 0, 0, 0, 0.1, 0, np.zeros(6)]  # off in north, pitch
        cover = Coverage(P, {"heave": [1], "pitch": [3]})
        u5, out = cover.command(40, far, {"heave": [1.0] * 6, "pitch": None}, (X[40], U[40]))
        held = SafeHold(P)
        held.engage(far)
        want = hold.follow(far, X[40], U[40]) if follows else held.inputs(far)
        assert out == ["pitch"] and u5[3] == pytest.approx(want[3]), (gap, follows)


def test_a_controller_back_to_a_far_target_stays_held_until_the_target_is_back():
    """A held controller whose plans come back while the robot is further than
    FOLLOW_GAP_M from the target stays under the hold (its plans chase a target that ran on
    without the robot) until the target is within the gap, or REJOIN_WAIT_S have passed
    (a force the planner's model lacks can keep the robot off any target it plans); one
    back to a target within the gap, or with no target known, takes its inputs back at
    once, and is not held again while it plans."""
    from plant.core import FOLLOW_GAP_M, REJOIN_WAIT_S, Coverage

    x = np.zeros(12)
    far = (np.r_[FOLLOW_GAP_M + 0.01, 0, 0, np.zeros(9)], np.zeros(5))
    near = (np.r_[FOLLOW_GAP_M - 0.01, 0, 0, np.zeros(9)], np.zeros(5))
    plan = [[0.5] * 5] * 10  # all five inputs 0.5, ten steps
    wait = round(REJOIN_WAIT_S / DT)
    for target, held_for in ((far, wait), (near, 0), (None, 0)):
        cover = Coverage(P, {"cmpc": [0, 1, 2, 3, 4]})
        assert cover.command(0, x, {"cmpc": None}, target)[1] == ["cmpc"]
        for k in range(1, wait + 50):
            u5, out = cover.command(k, x, {"cmpc": plan}, target)
            assert out == (["cmpc"] if k <= held_for else []), (target, k)
            if not out:
                assert u5 == pytest.approx([0.5] * 5)
    cover = Coverage(P, {"cmpc": [0, 1, 2, 3, 4]})
    cover.command(0, x, {"cmpc": None}, far)
    assert cover.command(1, x, {"cmpc": plan}, far)[1] == ["cmpc"]
    assert cover.command(2, x, {"cmpc": plan}, near)[1] == []  # the target is back
    assert cover.command(3, x, {"cmpc": plan}, far)[1] == []  # it plans: not held again


def test_safe_hold_inputs_are_finite_for_any_state():
    hold = SafeHold(P)
    rng = np.random.default_rng(3)
    hold.engage(np.zeros(12))
    for _ in range(200):
        x = rng.normal(scale=[5] * 3 + [1.4] * 3 + [3] * 6)
        u = hold.inputs(x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.asarray(P.tau_max))


# -- real processes over Zenoh -------------------------------------------------------------


def position_errors(states) -> tuple[np.ndarray, np.ndarray]:
    """(t, |p - p_helix(t)|) of recorded states, against the helix formula itself."""
    t = np.array([s["t"] for s in states])
    pos = np.array([s["eta"][:3] for s in states])
    ref = HelixPath().position(t)
    return t, np.linalg.norm(pos - ref, axis=1)


def misses_by_controller(thrusts) -> dict:
    out: dict = {}
    for th in thrusts:
        for c in th["deadline_miss"]:
            out[c] = out.get(c, 0) + 1
    return out


def kill_heave_after_5s(run) -> None:
    """SIGKILL heave 5 s in (on the path since 3.4 s); then follow its successor's
    scheduling tier from /proc: the nice values of its threads as soon as it is seen, and
    once it plans again."""
    assert run.ready(), run.stderr()[-2000:]
    time.sleep(5.0)  # real time: sim time follows the wall clock
    old = agent_pid(run.port, "heave")
    others = {name: agent_pid(run.port, name) for name in ("surge", "roll", "pitch", "yaw")}
    assert old
    run.data["kill_ns"] = time.time_ns()
    os.kill(old, signal.SIGKILL)
    new = wait_for(
        lambda: agent_pid(run.port, "heave") not in (None, old) and agent_pid(run.port, "heave"), 30
    )
    assert new
    # seen in its warm-up tier (launch.py sets it just after the start: poll a moment)
    warmup = {priority.Tier(priority.WARMUP_NICE).describe()}
    wait_for(lambda: priority.tiers_of_threads(new) == warmup, 5, every=0.01)
    run.data["warming"] = priority.tiers_of_threads(new)
    run.data["others_while_warming"] = {
        n: priority.tiers_of_threads(pid) for n, pid in others.items()
    }
    # promoted as it declares itself ready (within its warm-up, bounded): every thread
    run.data["ready"] = wait_for(
        lambda: len(t := priority.tiers_of_threads(new)) == 1 and t != run.data["warming"] and t,
        60,
    )


scenario(
    "killed",
    ["--duration", "25", "--clock", "realtime"],
    kill_heave_after_5s,
    users=("test_a_killed_agent_is_restarted_and_tracking_recovers",),
    # its claim is about the other controllers' deadlines beside one CPU hog: a second
    # realtime run beside it would take them (measured: 6-8 misses each at a 56 ms p50)
    exclusive=True,
)


@realtime
def test_a_killed_agent_is_restarted_and_tracking_recovers(background):
    """SIGKILL of an agent 5 s into a 25 s real-time run: launch.py restarts it, the
    plant covers the gap, the run completes, and tracking is back over the last 10 s."""
    run = background["killed"].result()
    err = run.stderr()
    assert run.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    assert run.left == []
    s = load_summary(run.out)
    assert s["completed"] and s["steps"] == 250
    assert [(r["role"], r["attempt"], r["reason"]) for r in s["restarts"]] == [
        ("heave", 1, "killed by SIGKILL")
    ]
    msgs = read_run(run.out).messages(valid_only=True)
    events = [m.data for m in msgs if "/event/" in m.topic]
    assert any(e["kind"] == "restart" and e["source"] == "launch" for e in events)
    states = sorted((m.data for m in msgs if m.topic.endswith("/state")), key=lambda x: x["seq"])
    assert [x["seq"] for x in states] == list(range(251))
    # the restart is recorded at the step of the kill (launch.py polls every 0.2 s), on a
    # slow machine too, where the plant's clock may have slipped before it
    at_kill = max(x["seq"] for x in states if x["stamp_ns"] <= run.data["kill_ns"])
    assert at_kill <= s["restarts"][0]["step"] <= at_kill + 10, (at_kill, s["restarts"])
    # the restarted heave agent's plans are applied again: plans of it after the restart
    k_restart = s["restarts"][0]["step"]
    assert any(m.data["seq"] > k_restart + 20 for m in msgs if m.topic.endswith("/plan/heave"))
    # the gap was longer than a plan's horizon: the safe hold covered it, then let go
    assert s["safe_hold_steps"].get("heave", 0) > 0 and set(s["safe_hold_steps"]) == {"heave"}
    kinds = [
        e["kind"]
        for e in events
        if e["source"] == "plant" and e["kind"] in ("fallback", "recovered")
    ]
    assert kinds == ["fallback", "recovered"]
    # the successor warmed up below the running controllers, then took their tier
    tiers = s["priorities"]
    if tiers["permitted"]:
        control = {priority.Tier(**tiers["tiers"]["control"]).describe()}
        assert run.data["warming"] == {priority.Tier(priority.WARMUP_NICE).describe()}
        assert run.data["ready"] == control, run.data
        assert all(t == control for t in run.data["others_while_warming"].values()), run.data
    else:  # documented fallback: one tier for all controllers
        assert run.data["warming"] == run.data["ready"]
    t, e = position_errors(states)
    last10 = np.sqrt(np.mean(e[t >= 15.0 - 1e-9] ** 2))
    print(f"\nkilled heave: RMS over the last 10 s {100 * last10:.4f} cm")
    # measured 0.0193 cm beside a hog on a loaded machine (2026-12-21), as without the kill
    assert last10 <= 0.0005
    thrusts = [m.data for m in msgs if m.topic.endswith("/thrust")]
    assert all(
        np.all(np.isfinite(th["u_cmd"]))
        and np.all(np.abs(th["u_cmd"]) <= np.asarray(P.tau_max) + 1e-9)
        for th in thrusts
    )
    # the others kept their deadlines through the kill and the restart: a few misses each
    misses = misses_by_controller(thrusts)
    print(f"\ndeadline misses {misses}; step latency p50 {s['step_latency_ms']['p50']:.1f} ms")
    assert all(n <= 5 for c, n in misses.items() if c != "heave"), misses


def stop_pitch_after_3s(run) -> None:
    assert run.ready(), run.stderr()[-2000:]
    time.sleep(3.0)
    old = agent_pid(run.port, "pitch")
    assert old
    os.kill(old, signal.SIGSTOP)


scenario(
    "hung",
    ["--duration", "40", "--clock", "realtime"],
    stop_pitch_after_3s,
    users=("test_a_hung_agent_is_killed_and_restarted_and_the_safe_hold_covers_it",),
    exclusive=True,  # as "killed": the others' deadlines are what it checks
)


@realtime
def test_a_hung_agent_is_killed_and_restarted_and_the_safe_hold_covers_it(background):
    """SIGSTOP of an agent in a real-time run: the plant's safe hold takes its input once
    its last plan runs out; when its liveliness lapses (the Zenoh lease, 10 s) launch.py
    kills and restarts it; its plans are applied again and tracking recovers."""
    run = background["hung"].result()
    assert run.returncode == 0, run.stderr()[-3000:]
    assert run.left == []
    s = load_summary(run.out)
    assert s["completed"] and s["steps"] == 400
    assert [(r["role"], r["reason"]) for r in s["restarts"]] == [
        ("pitch", "hung (its liveliness token expired)")
    ]
    restart = s["restarts"][0]["step"]
    msgs = read_run(run.out).messages(valid_only=True)
    thrusts = sorted(
        (m.data for m in msgs if m.topic.endswith("/thrust")), key=lambda th: th["seq"]
    )
    held = [th["seq"] for th in thrusts if "pitch" in th.get("fallback", {})]
    assert (
        held
        and set(s["safe_hold_steps"]) == {"pitch"}
        and s["safe_hold_steps"]["pitch"] == len(held)
    )
    # one hold, from the step its last plan ran out to the step it planned again
    assert held == list(range(held[0], held[-1] + 1))
    applied = [
        th["seq"] for th in thrusts if th["seq"] < held[0] and "pitch" not in th["deadline_miss"]
    ]
    assert held[0] == applied[-1] + s["horizon"]  # its last plan applied, shifted, covered the rest
    # released only by its successor, after its restart (the lease, ~10 s, then
    # HANG_GRACE_S), within a warm-up's time of it: 10 s, on a slow machine too
    assert restart < held[-1] < restart + 100, (restart, held[-1])
    assert not [th for th in thrusts if th["seq"] > held[-1] and "pitch" in th["deadline_miss"]][
        5:
    ]  # it keeps up
    assert all(np.all(np.abs(th["u_cmd"]) <= np.asarray(P.tau_max) + 1e-9) for th in thrusts)
    # the others do not wait for the hung one but when its readmission is due (1, 2, 4, ...
    # steps after it was late, then every READMIT_EVERY): at most one miss each at each of
    # those waits (on a slow machine a 20 ms wait can carry a step past its deadline), and
    # one at the first wait; waiting every step would miss ~150
    absent = held[-1] - (held[0] - s["horizon"])
    waits = 1 + sum(readmission_due(d) for d in range(1, absent + 1))
    misses = misses_by_controller(thrusts)
    p50 = s["step_latency_ms"]["p50"]
    print(f"\ndeadline misses {misses} (at most {waits}); step latency p50 {p50:.1f} ms")
    assert all(n <= waits for c, n in misses.items() if c != "pitch"), misses
    states = sorted((m.data for m in msgs if m.topic.endswith("/state")), key=lambda x: x["seq"])
    t, e = position_errors(states)
    assert t[-1] - held[-1] * DT >= 12.0  # the tracking window below starts after the release
    assert np.sqrt(np.mean(e[t >= 30.0 - 1e-9] ** 2)) <= 0.03  # its last 10 s


scenario(
    "faults",
    [
        "--duration",
        "30",
        "--clock",
        "realtime",
        "--faults",
        "plan/*:drop=0.1,delay=0.05@1",
        "--fault-seed",
        "11",
    ],
    users=("test_dropped_and_delayed_plans_in_realtime",),
    # alone: beside a foreground realtime run, two CPU hogs and a slow day, the combined
    # rounds missed 51 deadlines beyond the injected ones and flew 0.116 cm off the path
    # (the bound 0.06 cm); alone beside the two hogs 0.027 cm, none beyond them (2026-12-24)
    exclusive=True,
)


@realtime
def test_dropped_and_delayed_plans_in_realtime(background):
    """10 % of plan messages dropped and 5 % delayed by one step (seeded injector
    in every controller's transport), --clock realtime: DMPC stays within 5 cm RMS, and no
    late (stale) plan is ever applied as if current — checked input by input from the
    recording: a controller's input at step k is its step-k plan's first sample when that
    plan was in by the deadline, else the sample k - s of its last plan applied (step s)."""
    run = background["faults"].result()
    assert run.returncode == 0, run.stderr()[-3000:]
    assert run.left == []
    s = load_summary(run.out)
    assert s["completed"] and s["steps"] == 300, s["unrecorded"]
    t, e = path_errors(run.out)
    print(f"\ndropped and delayed plans: max error from 5 s {e[t >= 5].max() * 100:.3f} cm, "
          f"{s['deadline_misses']} deadline misses")  # fmt: skip
    assert e[t >= 5].max() <= ONCE_ON_PATH_MAX_M
    msgs = read_run(run.out).messages(valid_only=True)
    events = [m.data for m in msgs if "/event/" in m.topic]
    injected = {e["source"]: e["data"]["by_kind"] for e in events if e["kind"] == "faults_injected"}
    assert set(injected) == set(SUBSYSTEMS)  # every agent injected and said so
    sent = {c: sum(1 for m in msgs if m.topic.endswith(f"/plan/{c}")) for c in SUBSYSTEMS}
    for c, kinds in injected.items():
        total = sent[c] + kinds.get("drop", 0)  # the recorder saw every plan not dropped
        assert (
            0.05 < kinds.get("drop", 0) / total < 0.15
            and 0.01 < kinds.get("delay", 0) / total < 0.10
        ), (c, kinds, total)
    finals = {
        (m.data["seq"], m.data["controller"]): m.data
        for m in msgs
        if "/plan/" in m.topic and m.data["final"]
    }
    thrusts = sorted(
        (m.data for m in msgs if m.topic.endswith("/thrust")), key=lambda th: th["seq"]
    )
    misses = sum(len(th["deadline_miss"]) for th in thrusts)
    assert misses == s["deadline_misses"] > 0
    late_arrivals = 0
    last: dict = {}
    for th in thrusts:
        k = th["seq"]
        for i, c in enumerate(SUBSYSTEMS):
            if c in th["deadline_miss"]:
                late_arrivals += (k, c) in finals  # delayed: recorded, never applied
                s0 = last.get(c)
                if s0 is not None and k - s0 < len(finals[(s0, c)]["u"]):
                    assert th["u_cmd"][i] == finals[(s0, c)]["u"][k - s0], (k, c)
            else:
                assert th["u_cmd"][i] == finals[(k, c)]["u"][0], (k, c)
                last[c] = k
    assert late_arrivals > 0  # some delayed plans did arrive, one step late, unused


SUBSYSTEMS = ("surge", "heave", "roll", "pitch", "yaw")


def test_fault_spec_parsing_and_seeded_injection():
    from common.bus.faults import FaultInjector, parse_faults

    rules = parse_faults("plan/*:drop=0.1,delay=0.05@2; state:reorder=0.5")
    assert (
        rules[0].matches("plan/surge")
        and not rules[0].matches("plan")
        and not rules[0].matches("state")
    )
    assert rules[0].delay_steps == 2 and rules[1].matches("state")
    for bad, why in [
        ("plan", "expected KEYS:FAULT"),
        ("plan/*:foo=1", "unknown fault"),
        ("x:drop=2", r"in \[0, 1\]"),
        ("x:delay=0.1@0", "at least 1"),
        ("x:drop=0.6,delay=0.6", "more than 1"),
        ("x:drop=a", "must be a number"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_faults(bad)

    def run(seed):
        fi = FaultInjector(rules, seed, "surge")
        out = [int(p) for k in range(400) for p in fi.outgoing("plan/surge", k, str(k).encode())]
        return out, fi.summary()["by_kind"]

    out, kinds = run(5)
    assert run(5) == (out, kinds)  # seeded: reproducible
    assert run(6)[0] != out
    # every message sent once, but the dropped ones and those still held (delayed past the end)
    assert (
        400 - kinds["drop"] - 2 <= len(out) <= 400 - kinds["drop"]
        and kinds["drop"] > 0
        and kinds["delay"] > 0
    )
    assert len(set(out)) == len(out)  # no duplicates asked for
    # a delayed message goes out at step seq + 2, behind newer ones, never later
    late = [(i, v) for i, v in enumerate(out) if i and v < out[i - 1]]
    assert late and all(v + 1 <= max(out[:i]) <= v + 2 for i, v in late)
    # the other key: every message or its successor, each exactly once
    fi = FaultInjector(rules, 1, "plant")
    got = [int(p) for k in range(100) for p in fi.outgoing("state", k, str(k).encode())]
    assert sorted(got) == list(range(100)) or sorted(got) == list(
        range(99)
    )  # a reorder may hold the last one
    assert got != sorted(got)


def test_held_back_messages_are_sent_at_the_end_not_lost():
    from common.bus.faults import FaultInjector, parse_faults

    fi = FaultInjector(parse_faults("plan/*:reorder=1"), 0, "surge")
    sent = [p for k in range(5) for p in fi.outgoing("plan/surge", k, str(k).encode())]
    assert [int(p) for p in sent] == [0, 1, 2, 3]  # each one behind the next
    assert fi.flush() == [("plan/surge", b"4")]  # the last, held, goes out at close
    assert fi.flush() == []


def test_each_held_controller_keeps_the_pose_of_its_own_hold():
    """Heave held from step 0 (depth 0.4), yaw from step 5 (after a turn): yaw holds the
    heading of step 5, not that of heave's hold."""
    from plant.core import Coverage

    cover = Coverage(P, {"heave": [1], "yaw": [4]})
    x = np.zeros(12)
    x[2], x[5] = 0.4, 0.1
    cover.command(0, x, {"heave": None, "yaw": [0.0] * 6})  # heave out (no plan ever)
    x[5] = 0.7  # the robot turned meanwhile
    _, out = cover.command(6, x, {"heave": None, "yaw": None})  # yaw's plan of step 0 ran out
    assert out == ["heave", "yaw"]
    assert cover.holds["yaw"].hold[5] == 0.7 and cover.holds["heave"].hold[5] == 0.1
    u5, _ = cover.command(7, x, {"heave": None, "yaw": None})
    assert abs(u5[4]) < 1e-9  # at the heading it holds: no yaw moment


def test_a_late_peer_is_waited_for_again_soon_then_every_few_seconds():
    """A peer late at a wait is waited for again 1, 2, 4, ..., 32 steps later, then every
    32: a slow peer is back the step after; a hung one costs 14 waits in 300 steps, not 300."""
    due = [d for d in range(0, 301) if readmission_due(d)]
    assert due[:6] == [1, 2, 4, 8, 16, 32] and all(
        b - a <= READMIT_EVERY for a, b in zip(due, due[1:], strict=False)
    )
    assert len(due) == 14 and not readmission_due(0) and not readmission_due(3)


AGENTS = ("surge", "heave", "roll", "pitch", "yaw")


def stop_every_agent_for_2s(run) -> None:
    assert run.ready(), run.stderr()[-2000:]
    time.sleep(6.0)  # on the path since 3.4 s
    pids = [agent_pid(run.port, name) for name in AGENTS]
    assert all(pids)
    run.stopped_at = time.monotonic()
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    time.sleep(2.0)
    for pid in pids:
        os.kill(pid, signal.SIGCONT)


scenario(
    "outage",
    ["--duration", "32", "--clock", "realtime"],
    stop_every_agent_for_2s,
    users=("test_after_every_agent_stopped_2_s_the_target_restarts_from_the_robot",),
    exclusive=True,
)


@realtime
def test_after_every_agent_stopped_2_s_the_target_restarts_from_the_robot(background):
    """Realtime, every agent SIGSTOPped for 2 s and continued: the plant's safe hold holds
    the robot while the old target runs on; the planner sees the robot far from it and
    plans the target from where the hold brings the robot, the path resumed at its point
    nearest the robot (a join of the robot's drift, not of the target's run-on); the plant
    hands the agents their inputs back only once the target is back within FOLLOW_GAP_M
    of the robot, so the controllers never chase a point half a metre away; tracking is
    back within 2 cm of the path within 10 s."""
    run = background["outage"].result()
    assert run.returncode == 0, run.stderr()[-3000:]
    msgs = read_run(run.out).messages(valid_only=True)
    thrusts = sorted((m.data for m in msgs if m.topic.endswith("/thrust")), key=lambda x: x["seq"])
    held = [th["seq"] for th in thrusts if th.get("fallback")]
    assert held, "the safe hold never took over"
    events = [m.data for m in msgs if "/event/" in m.topic]
    replans = [e for e in events if e["kind"] == "replan"]
    assert replans and replans[0]["seq"] >= held[0] - 10, (replans[:2], held[:2])
    truth = {m.data["seq"]: m.data for m in msgs if m.topic.endswith("/truth")}
    targets = [m.data for m in msgs if m.topic.endswith("/target")]
    replanned = [w for w in targets if w["reason"] == "replan"]
    assert replanned
    for w in replanned:  # each starts at the robot (its state one step before), not the target
        robot = np.asarray(truth[w["seq"] - 1]["eta"][:3])
        # from where the hold was predicted to bring it: measured 1.2 cm off (2026-12-21)
        assert np.linalg.norm(np.asarray(w["x"][0][:3]) - robot) < 0.035
    # the path resumed near the robot: a join of its drift under the hold (measured 31 cm
    # from the path, 2026-12-21), not of the 1 m and more the old target ran on
    join = np.linalg.norm(np.subtract(replanned[0]["x"][0][:3], replanned[0]["eta_ref"][0][:3]))
    assert join < 0.5, join
    # planned ahead of the plant, from the held robot: its window starts seconds after
    # the state it was planned on (an ordinary replan starts the step after)
    assert replanned[0]["seq"] - replans[0]["seq"] >= 10, (replans[0]["seq"], replanned[0]["seq"])
    # every controller handed back its inputs with the robot within the gap of the target
    from plant.core import FOLLOW_GAP_M

    refs = {m.data["seq"]: m.data for m in msgs if m.topic.endswith("/reference")}
    for a, b in zip(thrusts, thrusts[1:], strict=False):
        if b["seq"] not in refs or b["seq"] not in truth:
            continue  # (not recorded: summary.json names such steps)
        for c in set(a.get("fallback") or {}) - set(b.get("fallback") or {}):
            gap = np.linalg.norm(np.subtract(truth[b["seq"]]["eta"][:3],
                                             refs[b["seq"]]["x_ref"][0][:3]))  # fmt: skip
            assert gap <= FOLLOW_GAP_M, (c, b["seq"], gap)
    back = held[-1] * DT  # the agents plan again
    t = np.array([truth[k]["t"] for k in sorted(truth)])
    e = np.array([np.linalg.norm(np.subtract(truth[k]["eta"][:3], truth[k]["eta_ref"][:3]))
                  for k in sorted(truth)])  # fmt: skip
    gap = e[(t >= held[0] * DT) & (t <= back)].max()
    after = t >= back + 10.0
    print(f"\noutage: safe hold {len(held)} steps, robot up to {100 * gap:.1f} cm off the path; "
          f"{len(replans)} replans; max {100 * e[after].max():.2f} cm 10 s after")  # fmt: skip
    assert gap > 0.1  # the outage took it off (else this tests nothing)
    assert load_summary(run.out)["planner"]["replans"] == len(replans)
    assert after.sum() >= 50 and e[after].max() < 0.02
