"""launch.py end to end: real processes over real Zenoh on loopback, the MCAP read back.

Tracking is measured here from the recorded states against the path itself (the helix
formula or the CSV samples), independently of the summary's own computation."""

import os
import signal
import subprocess
import time

import numpy as np
import pytest
from e2e import (
    ONCE_ON_PATH_MAX_M,
    ROOT,
    agent_pid,
    first_copies,
    free_port,
    launch_cmd,
    load_summary,
    run_launch,
    wait_for,
    wait_no_processes,
)
from paths import PATHS, write_csv

from agents.core import SUBSYSTEM_NAMES
from common.model.params import DT, RobotParams
from common.recording.mcap_io import read_recording
from common.reference.path import CsvPath, HelixPath

P = RobotParams()
RUN_TOPICS = ["state", "reference", "thrust", "event/plant", "event/planner", "path"] + [
    f"plan/{n}" for n in SUBSYSTEM_NAMES
]
FOXGLOVE_TOPICS = [
    "foxglove/tf",
    "foxglove/pose",
    "foxglove/path",
    "foxglove/reference_path",
    "foxglove/target_path",
    "foxglove/scene",
    "foxglove/log",
    "foxglove/thrusters",
    "foxglove/horizons",
]


def errors_against_path(states, path):
    """(t, |p - path(t)|) of the recorded states, recomputed from the path itself."""
    t = np.array([s["t"] for s in states])
    p = np.array([s["eta"][:3] for s in states])
    return t, np.linalg.norm(p - path.position(t), axis=1)


def rms_max(e) -> tuple[float, float]:
    return float(np.sqrt(np.mean(np.square(e)))), float(np.max(e))


def rms_after(states, path, t0: float = 10.0) -> tuple[float, float]:
    """RMS and max of the error against the path from t0 on (the start from rest left out:
    named so wherever it is used)."""
    t, e = errors_against_path(states, path)
    return rms_max(e[t >= t0 - 1e-9])


def plans_of(plans: list, final: dict) -> dict:
    """The round plan a final plan repeats."""
    return next(p for p in plans if (p["seq"], p["round"]) == (final["seq"], final["round"]))


def check_recording(mcap, steps, robot="rov0", horizon=6):
    rec = read_recording(str(mcap))
    assert rec.finished, "the MCAP was not finished"
    by_topic = rec.by_topic()
    schemas = rec.schema_of_topic()
    root = f"dmpc/{robot}/"
    for t in RUN_TOPICS + FOXGLOVE_TOPICS:
        assert root + t in by_topic, f"missing topic {t}"
    for t in RUN_TOPICS:
        want = "dmpc." + t.split("/")[0]
        assert schemas[root + t] == want
    for t in FOXGLOVE_TOPICS:
        assert schemas[root + t].startswith("foxglove.")
    for n in SUBSYSTEM_NAMES:  # every exchange round's plans, on a key of their own
        assert schemas[root + f"round/{n}"] == "dmpc.plan"
    states = [e.data for e in first_copies(by_topic[root + "state"])]
    assert [s["seq"] for s in states] == list(range(steps + 1)), "state seq has gaps"
    assert states[-1]["final"] and not any(s["final"] for s in states[:-1])
    for e in by_topic[root + "state"]:  # received after it was sent; at its simulated time
        assert e.publish_time >= e.data["stamp_ns"] - 5_000_000
        assert e.log_time == round(e.data["t"] * 1e9)
    # the timeline is the run's simulated time (the summary's times are the messages' own)
    times = [e.log_time for e in rec.entries]
    assert max(times) - min(times) == round(steps * DT * 1e9)
    umax = np.asarray(P.tau_max)
    for name in SUBSYSTEM_NAMES:
        final = [e.data for e in first_copies(by_topic[root + f"plan/{name}"])]
        plans = [e.data for e in first_copies(by_topic[root + f"round/{name}"])]
        assert all(p["final"] for p in final) and not any(p["final"] for p in plans)
        assert [p["seq"] for p in final] == list(range(steps))
        # every round of every step, up to its final one (whose plan it is again)
        last = {p["seq"]: p["round"] for p in final}
        assert sorted((p["seq"], p["round"]) for p in plans) == [
            (k, r) for k in range(steps) for r in range(last[k] + 1)
        ], "plans missing from the recording"
        if any(p.get("response") for p in plans):  # combined rounds (the default)
            # a final plan is its own column of the last combination, which no round
            # repeats; the next step's first round starts from it, shifted
            first = {p["seq"]: p for p in plans if p["round"] == 0}
            assert all(first[k + 1]["u"][:-1] == final[k]["u"][1:] for k in range(steps - 1))
        else:  # mixed rounds: a final plan is its last round's again
            assert all(p["u"] == plans_of(plans, p)["u"] for p in final)
        i = SUBSYSTEM_NAMES.index(name)
        for p in plans:
            u = np.asarray(p["u"], float)
            assert u.shape == (horizon,) and np.all(np.isfinite(u))
            assert np.all(np.abs(u) <= umax[i] + 1e-9)
            assert np.asarray(p["x_pred"]).shape == (horizon + 1, 12)
            assert p["status"] and p["solve_ms"] >= 0
    thrusts = [e.data for e in by_topic[root + "thrust"]]
    assert [th["seq"] for th in thrusts] == list(range(steps))
    for th in thrusts:
        assert np.all(np.isfinite(th["thrusts"])) and np.all(
            np.abs(th["thrusts"]) <= np.asarray(P.geometry.thrust_max) + 1e-9
        )
        assert th["plans_in_ns"] >= th["state_stamp_ns"]
    return rec, states, thrusts


def test_default_run_joins_the_helix_and_tracks_it(tmp_path):
    """The README's demo: python launch.py --duration 40 (default settings). Measured
    (lockstep: the same on any machine, 2026-12-21): whole run 4.66 cm RMS, 21.5 cm max
    (the start, from rest); joined the path (within 5 cm from then on) at 3.4 s; from 5 s
    on 0.022 cm at most; the last 10 s 0.019 cm mean. Each bound sits near what a
    regression would cross."""
    out = tmp_path / "run"
    proc, port = run_launch(out, "--duration", "40")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert wait_no_processes(port) == []
    rec, states, thrusts = check_recording(out / "run.mcap", 400)
    t, e = errors_against_path(states, HelixPath())
    rms, mx = rms_max(e)
    print(f"\nwhole run RMS {rms * 100:.3f} cm, max {mx * 100:.2f} cm; last 10 s mean "
          f"{e[t >= 30].mean() * 100:.4f} cm")  # fmt: skip
    assert rms <= 0.055 and mx <= 0.24, (rms, mx)
    assert e[t >= 30].mean() <= 0.0004  # the last 10 s: 0.019 cm
    assert np.all(e[t >= 5] <= ONCE_ON_PATH_MAX_M)  # on the path from 5 s: 0.022 cm at most
    s = load_summary(out)
    for key in (
        "controller",
        "steps",
        "rms_position_error_m",
        "max_position_error_m",
        "joined_s",
        "joined_rms_position_error_m",
        "joined_max_position_error_m",
        "solve_ms",
        "step_latency_ms",
        "deadline_misses",
        "mcap",
    ):
        assert key in s
    assert s["controller"] == "dmpc" and s["steps"] == 400 and s["deadline_misses"] == 0
    assert s["completed"] and s["errors"] == []
    assert s["cost_steps"] == 400  # every plan carries its plant-wide cost
    # the summary's numbers are the recording's
    assert s["rms_position_error_m"] == pytest.approx(rms, rel=1e-9, abs=1e-12)
    assert s["max_position_error_m"] == pytest.approx(mx, rel=1e-9, abs=1e-12)
    joined = t >= s["joined_s"] - 1e-9
    assert np.all(e[joined] <= s["join_bound_m"]) and e[~joined][-1] > s["join_bound_m"]
    assert (s["joined_rms_position_error_m"], s["joined_max_position_error_m"]) == pytest.approx(
        rms_max(e[joined]), rel=1e-9, abs=1e-12
    )
    assert 3.0 <= s["joined_s"] <= 5.0
    lat = [(th["plans_in_ns"] - th["state_stamp_ns"]) / 1e6 for th in thrusts]
    assert s["step_latency_ms"]["p50"] == pytest.approx(float(np.percentile(lat, 50)))
    assert set(s["solve_ms"]) == set(SUBSYSTEM_NAMES)
    for v in s["solve_ms"].values():
        assert 0 < v["p50"] <= v["p99"] <= v["max"] < 10_000  # loose sanity bound only
    assert "whole run: RMS" in proc.stdout and "joined the path   at" in proc.stdout
    # Foxglove's own reader (@mcap/core) reads the run's file; foxglove.* messages validate
    from test_foxglove_js import run_check

    code, js, err = run_check(out / "run.mcap")
    assert code == 0 and js["ok"], (js, err)
    assert js["messages"] == len(rec.entries) and js["foxglove_validated"] > 0


#: RMS error bound from 10 s on of each CSV path's 20 s run, m: measured (lockstep)
#: 0.0023 cm on the weave, 0.041 cm on the fast circle (2026-12-21)
CSV_RMS_MAX_M = {"weave": 5e-5, "fast_circle": 0.0008}


@pytest.mark.parametrize("shape", ["weave", "fast_circle"])
def test_csv_reference_tracks_within_3cm(tmp_path, shape):
    csv = write_csv(tmp_path / f"{shape}.csv", PATHS[shape], 21.0)
    out = tmp_path / "run"
    proc, port = run_launch(out, "--reference", str(csv), "--duration", "20", "--robot", "csvbot")
    assert proc.returncode == 0, proc.stderr[-3000:]
    _, states, _ = check_recording(out / "run.mcap", 200, robot="csvbot")
    rms, _ = rms_after(states, CsvPath(csv))
    assert rms <= CSV_RMS_MAX_M[shape], f"RMS {rms * 100:.4f} cm"


def test_paper_formulation_runs_across_processes(tmp_path):
    """--dmpc paper --weights paper, the paper's scheme: one exchange per step, initialised
    by a centralised solve; it tracks as the same scheme in one process does."""
    out = tmp_path / "run"
    proc, _ = run_launch(out, "--dmpc", "paper", "--weights", "paper", "--duration", "15")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rec, states, _ = check_recording(out / "run.mcap", 150)
    plans = [e.data for e in rec.by_topic()["dmpc/rov0/plan/surge"]]
    assert {p["round"] for p in plans} == {0} and all(p["final"] for p in plans)
    rms, _ = rms_after(states, HelixPath())
    # from 10 s on: measured 0.0624 cm (2026-12-21), as in one process (tests/test_core.py)
    assert rms <= 0.0012, rms


def test_a_cold_cache_compiles_into_cache_dir_within_the_startup_timeout(tmp_path):
    """--cache-dir pointing at an empty directory: every agent compiles its problem to C
    there (about 22 s of start-up on the 2-core machine, against 5 s warm) and the run
    still starts within half the default start-up timeout; no temporary file is left."""
    cache = tmp_path / "cold"
    out = tmp_path / "run"
    t0 = time.monotonic()
    proc, _ = run_launch(
        out, "--duration", "3", "--cache-dir", str(cache), "--startup-timeout", "90"
    )
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr[-3000:]
    names = sorted(f.name for f in cache.iterdir())
    assert not [n for n in names if n.endswith(".part")], names
    assert sum(n.startswith("r_coop_") for n in names) == len(SUBSYSTEM_NAMES), names
    assert any(n.startswith("rollout_") for n in names), names
    assert load_summary(out)["completed"] and wall < 150  # loose sanity bound only


# Ctrl-C (SIGINT to launch.py alone and to its process group, both clocks): tests/test_durability.py


def test_a_dying_agent_beyond_its_restarts_ends_the_run_with_a_clear_error(tmp_path):
    out = tmp_path / "run"
    port = free_port()
    err_file = open(tmp_path / "launch.err", "w+")  # a file, not a pipe nobody reads
    p = subprocess.Popen(
        launch_cmd(out, port, "--duration", "120", "--restarts", "0"),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=err_file,
        text=True,
    )
    try:
        assert wait_for(lambda: "processes ready" in (tmp_path / "launch.err").read_text(), 120)
        pid = agent_pid(port, "yaw")
        assert pid
        time.sleep(
            1.0
        )  # let a few steps run (not synchronisation: the outcome is the same either way)
        os.kill(pid, signal.SIGKILL)
        p.wait(60)
        err_file.seek(0)
        err = err_file.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 1
    last = [line for line in err.splitlines() if line.startswith("launch.py: error")]
    assert last and "yaw killed by SIGKILL" in last[-1] and "--restarts 0 used up" in last[-1]
    assert "Traceback" not in err
    assert wait_no_processes(port) == []
    assert read_recording(str(out / "run.mcap")).finished


def test_a_hung_agent_is_a_plan_that_never_comes(tmp_path):
    """SIGSTOP one agent: the plant waits --plan-timeout for its plan, then the run ends
    with an error naming it, a finished MCAP, and no process left (the stopped one too)."""
    out = tmp_path / "run"
    port = free_port()
    err_file = open(tmp_path / "launch.err", "w+")
    p = subprocess.Popen(
        # (the plant reads final plans only: it tells who is missing once the others have
        # given up waiting for it, --peer-timeout a round, and sent theirs)
        launch_cmd(out, port, "--duration", "120", "--plan-timeout", "8", "--peer-timeout", "1"),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=err_file,
        text=True,
    )
    try:
        assert wait_for(lambda: "processes ready" in (tmp_path / "launch.err").read_text(), 120)
        pid = agent_pid(port, "pitch")
        assert pid
        os.kill(pid, signal.SIGSTOP)
        p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    err_file.seek(0)
    err = err_file.read()
    assert p.returncode == 1
    last = [line for line in err.splitlines() if line.startswith("launch.py: error")]
    assert last and "no plan from pitch" in last[-1], err[-2000:]
    assert wait_no_processes(port) == []
    rec = read_recording(str(out / "run.mcap"))
    assert rec.finished
    errors = [e.data for e in rec.by_topic()["dmpc/rov0/event/plant"] if e.data["level"] == "error"]
    assert errors and errors[0]["source"] == "plant"


@pytest.mark.parametrize(
    "controller, u_shape, bound",
    # cmpc: N lists of 5; bsc: one list of 5. RMS from 10 s on of the 20 s run, measured
    # (lockstep, 2026-12-21): cmpc 0.0193 cm, bsc 0.87 cm
    [("cmpc", (6, 5), 0.0004), ("bsc", (5,), 0.018)],
)
def test_baseline_tracks_across_processes(tmp_path, controller, u_shape, bound):
    """--controller cmpc (centralised MPC) and bsc (backstepping): one process deciding
    all five inputs, with the same messages as the agents; from 10 s on cmpc within
    0.04 cm RMS, bsc 1.8 cm."""
    out = tmp_path / "run"
    proc, port = run_launch(out, "--controller", controller, "--duration", "20")
    assert proc.returncode == 0, proc.stderr[-3000:]
    by = read_recording(str(out / "run.mcap")).by_topic()
    plans = [e.data for e in by[f"dmpc/rov0/plan/{controller}"]]
    assert [p["seq"] for p in plans] == list(range(200)) and not any(
        t.startswith("dmpc/rov0/plan/surge") for t in by
    )
    umax = np.asarray(P.tau_max)
    for p in plans:
        u = np.asarray(p["u"], float)
        assert u.shape == u_shape and np.all(np.isfinite(u)) and np.all(np.abs(u) <= umax + 1e-9)
    rms, _ = rms_after([e.data for e in by["dmpc/rov0/state"]], HelixPath())
    assert rms <= bound, rms
    s = load_summary(out)
    assert s["controller"] == controller and set(s["solve_ms"]) == {controller}
    assert wait_no_processes(port) == []


#: RMS error bound from 10 s on under the paper's force (25 s), m: measured (lockstep, the
#: estimator in the loop) 0.678 cm DMPC (the combined rounds), 0.644 cm CMPC (2026-12-24);
#: the mixed rounds, the default before, 1.27 cm (2026-12-21): the DMPC's bound is the
#: CMPC's
PAPER_FORCE_RMS_MAX_M = {"dmpc": 0.008, "cmpc": 0.008}


@pytest.mark.parametrize("controller", ["dmpc", "cmpc"])
def test_mpc_stays_within_8mm_under_the_papers_disturbance(tmp_path, controller):
    out = tmp_path / "run"
    proc, port = run_launch(
        out, "--controller", controller, "--disturbance", "paper", "--duration", "25"
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rec = read_recording(str(out / "run.mcap"))
    by = rec.by_topic()
    states = [e.data for e in by["dmpc/rov0/state"]]
    rms, _ = rms_after(states, HelixPath())
    assert rms <= PAPER_FORCE_RMS_MAX_M[controller], f"RMS {rms * 100:.2f} cm"
    # the disturbance really acted: the recorded thrust messages carry it
    dist = np.array([e.data["disturbance"] for e in by["dmpc/rov0/thrust"]])
    assert np.abs(dist[:, :3]).max() > 4.9
    assert wait_no_processes(port) == []
