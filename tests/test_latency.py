"""Distributed latency accounting across real processes (``pytest -m latency``).

Checks that every hop's stamps are consistent and ordered, that each step's latency is
exactly the sum of its parts along the critical path, and that deadline misses are
counted exactly when a controller is made slow on purpose. Figures get loose bounds only;
the speed targets live in bench/."""

import numpy as np
import pytest
from e2e import first_copies, load_summary, run_launch, wait_no_processes

from analysis.summary import hop_latencies
from common.recording.mcap_io import read_recording

pytestmark = pytest.mark.latency


def topics(rec, robot="rov0"):
    by = rec.by_topic()
    root = f"dmpc/{robot}/"
    states = {e.data["seq"]: e for e in first_copies(by[root + "state"])}
    thrusts = [e.data for e in by[root + "thrust"]]
    plans = [e for t, es in by.items() if t.startswith(root + "plan/") for e in first_copies(es)]
    events = [e.data for t, es in by.items() if t.startswith(root + "event/") for e in es]
    return states, thrusts, plans, events


def test_stamps_are_ordered_and_step_latency_is_the_sum_of_its_parts(tmp_path):
    out = tmp_path / "run"
    proc, port = run_launch(out, "--duration", "8")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rec = read_recording(str(out / "run.mcap"))
    states, thrusts, plans, _ = topics(rec)
    for e in plans:
        p = e.data
        st = states[p["seq"]].data
        # plant sends state -> agent receives -> inputs ready -> plan sent -> recorded
        assert (
            st["stamp_ns"] <= p["state_recv_ns"] <= p["ready_ns"] <= p["stamp_ns"] <= e.publish_time
        )
        # on the timeline: at the simulated time of its step (it comes after that state),
        # or of the next one: the plant's next state, sent once the plant has every final
        # plan, may reach the recorder first (Zenoh orders messages per publisher only)
        assert round(st["t"] * 1e9) <= e.log_time <= round((st["t"] + 0.1) * 1e9)
    for th in thrusts:
        assert set(th["plan_recv_ns"]) == {"surge", "heave", "roll", "pitch", "yaw"}
        assert th["plans_in_ns"] == max(th["plan_recv_ns"].values())
        assert th["state_stamp_ns"] == states[th["seq"]].data["stamp_ns"]
        assert th["stamp_ns"] >= th["plans_in_ns"]
    finals = {(p.data["seq"], p.data["controller"]): p.data for p in plans if p.data["final"]}
    for th in thrusts:
        for c, t_in in th["plan_recv_ns"].items():
            assert t_in >= finals[(th["seq"], c)]["stamp_ns"]
    hops = hop_latencies([s.data for s in states.values()], [p.data for p in plans], thrusts)
    total = np.add(
        np.add(hops["critical_state_hop"], hops["critical_agent"]), hops["critical_plan_hop"]
    )
    step = [(th["plans_in_ns"] - th["state_stamp_ns"]) / 1e6 for th in thrusts]
    assert len(total) == len(step) == 80
    np.testing.assert_allclose(total, step, atol=1e-9)  # exact, in ns
    s = load_summary(out)
    assert (
        s["latency_ms"]["state_hop"]["n"] == 5 * 80 and s["latency_ms"]["plan_hop"]["n"] == 5 * 80
    )
    assert 0 < s["step_latency_ms"]["p50"] < 1000  # loose sanity bound
    assert wait_no_processes(port) == []


@pytest.mark.realtime
def test_realtime_run_holds_the_clock(tmp_path, alone):
    out = tmp_path / "run"
    proc, port = run_launch(out, "--duration", "6", "--clock", "realtime")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rec = read_recording(str(out / "run.mcap"))
    states, thrusts, _, events = topics(rec)
    assert sorted(states) == list(range(61)) and len(thrusts) == 60
    # the plant ticks on the wall clock every 0.1 s after the initial step: never early,
    # typically on time, and no drift (a stall of the shared 2-core machine delays one
    # tick, seen once at 101 ms; the schedule must not slip after it); timing bounds loose
    stamps = np.array([states[k].data["stamp_ns"] for k in range(1, 61)]) / 1e9
    lateness = stamps - (stamps[0] + 0.1 * np.arange(60))
    assert np.all(lateness > -0.005), lateness
    assert np.median(lateness) < 0.01 and lateness[-1] < 0.05, lateness
    assert abs(np.median(np.diff(stamps)) - 0.1) < 0.002
    s = load_summary(out)
    misses = sum(len(th["deadline_miss"]) for th in thrusts)
    assert (
        s["deadline_misses"] == misses == len([e for e in events if e["kind"] == "deadline_miss"])
    )
    assert s["clock"] == "realtime"
    assert wait_no_processes(port) == []


@pytest.mark.realtime
def test_deadline_misses_are_counted_exactly_for_a_slowed_controller(tmp_path, alone):
    """yaw holds back its final plan by 90 ms every 10th step (the deadline is 80 ms after
    the state): exactly those steps miss, for yaw only, each covered by yaw's previous
    plan shifted, each in the recording and the summary."""
    out = tmp_path / "run"
    proc, port = run_launch(
        out, "--duration", "6", "--clock", "realtime", "--dmpc", "paper", "--weights", "paper",
        "--slow", "yaw:90:10",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    rec = read_recording(str(out / "run.mcap"))
    _, thrusts, _, events = topics(rec)
    missed = {th["seq"]: th["deadline_miss"] for th in thrusts if th["deadline_miss"]}
    assert missed == {
        k: {"yaw": 1} for k in range(10, 60, 10)
    }  # step 0 is the untimed initialisation
    miss_events = [e for e in events if e["kind"] == "deadline_miss"]
    assert sorted(e["seq"] for e in miss_events) == list(range(10, 60, 10))
    assert all(e["data"]["controller"] == "yaw" and "shifted" in e["text"] for e in miss_events)
    assert load_summary(out)["deadline_misses"] == 5
    assert wait_no_processes(port) == []
