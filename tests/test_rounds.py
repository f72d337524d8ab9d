"""Exchange rounds that stop when the plans agree: the test every agent applies alone
(``agents.rounds``), and a lockstep run across processes in which all five stop at the
same round every step, the plant reading only the final plans."""

from __future__ import annotations

import math

import numpy as np
from e2e import load_summary, run_launch

from agents.rounds import converged, largest_change, wanted
from common.bus.keys import Keys
from common.control.registry import SUBSYSTEM_NAMES
from common.control.settings import MPCSettings
from common.recording.mcap_io import read_recording

KEYS = Keys("rov0")


def test_the_largest_change_of_any_sample_decides_and_a_missing_plan_never_agrees():
    now = {"surge": np.array([1.0, 2.0]), "yaw": np.array([0.0, -3.0])}
    before = {"surge": np.array([1.0, 2.5]), "yaw": np.array([0.25, -3.0])}
    assert largest_change(now, before) == 0.5
    assert converged(now, before, 0.75) and not converged(now, before, 0.5)
    assert not converged(now, now, 0.0)  # tol 0: every round, as many as --rounds
    assert largest_change(now, {"surge": before["surge"]}) == math.inf
    assert not converged({}, {}, 1.0)


def test_round_0_plans_on_the_final_plans_the_plant_applied_the_step_before():
    """The plant's reference names each controller's applied round: a peer that stopped
    at another round (or had no plan applied) is still found (or not waited for)."""
    assert wanted(5, 0, {"yaw": 1, "roll": 0}, ["yaw", "roll"]) == [(4, 1, "yaw"), (4, 0, "roll")]
    assert wanted(5, 0, {"roll": 0}, ["yaw"]) == [] and wanted(0, 0, {"yaw": 2}, ["yaw"]) == []
    assert wanted(5, 2, {}, ["yaw", "roll"]) == [(5, 1, "yaw"), (5, 1, "roll")]


def test_every_agent_stops_at_the_same_round_and_the_plant_reads_only_final_plans(tmp_path):
    """Lockstep, --round-tol 0.05: the five agents end each step at the same round (the
    recording's final plans), each final plan is its round's plan again (mixed rounds,
    the default), no round is planned past it, and some steps end before --rounds; the
    plant subscribes to the final plans only and the agents to the rounds' only. The
    summary counts the rounds."""
    out = tmp_path / "run"
    p, _ = run_launch(out, "--duration", "10", "--round-tol", "0.05")
    assert p.returncode == 0, p.stderr[-3000:]
    s = load_summary(out)
    assert s["rounds_disagree"] == 0 and sum(s["rounds_used"].values()) == s["steps"] == 100
    most = MPCSettings().rounds
    assert set(s["rounds_used"]) <= {str(r) for r in range(1, most + 1)}
    assert s["rounds_used"].get(str(most), 0) < 100
    rec = read_recording(str(out / "run.mcap"))
    finals, rounds = {}, {}
    for e in rec.entries:
        kind, name = KEYS.parse(e.topic)
        if kind == "plan":
            assert e.data["final"]
            finals.setdefault((e.data["seq"], name), e.data)
        elif kind == "round":
            assert not e.data["final"]
            rounds.setdefault((e.data["seq"], e.data["round"], name), e.data)
    for k in range(100):
        stop = {finals[(k, c)]["round"] for c in SUBSYSTEM_NAMES}
        assert len(stop) == 1, (k, stop)
        r = stop.pop()
        for c in SUBSYSTEM_NAMES:
            if MPCSettings().combine == "mixing":  # a final plan is its round's again
                assert finals[(k, c)]["u"] == rounds[(k, r, c)]["u"]
            elif k + 1 < 100:  # combined rounds: its own column of the last combination,
                # which no round repeats; the next step's first round starts from it
                assert finals[(k, c)]["u"][1:] == rounds[(k + 1, 0, c)]["u"][:-1]
            assert (k, r + 1, c) not in rounds
    ready = {
        e.data["source"]: e.data["data"]["subscriptions"]
        for e in rec.entries
        if KEYS.parse(e.topic)[0] == "event" and e.data["kind"] == "ready"
    }
    assert KEYS.plan_any in ready["plant"] and KEYS.round_any not in ready["plant"]
    for c in SUBSYSTEM_NAMES:
        assert KEYS.round_any in ready[c] and KEYS.plan_any not in ready[c]
    # on its target throughout: measured 0.033 cm at most (2026-12-21)
    assert s["tracking"]["target"]["whole"]["max_m"] < 0.0007
    # each step's reference names the rounds of the plans applied the step before
    refs = {e.data["seq"]: e.data for e in rec.entries if KEYS.parse(e.topic)[0] == "reference"}
    for k in range(1, 100):
        assert refs[k]["final_rounds"] == {c: finals[(k - 1, c)]["round"] for c in SUBSYSTEM_NAMES}
