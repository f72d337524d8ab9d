"""Faults: the plant's safe hold, supervision and restarts, message faults on the bus.
In-process checks of the cores first, then real processes over Zenoh."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
from e2e import ROOT, agent_pid, free_port, launch_cmd, load_summary, wait_no_processes

from common.mcap_io import read_run
from common.params import DT, INITIAL_STATE, RobotParams
from common.reference import HelixPath
from plant.core import PlantSimulator, SafeHold

P = RobotParams()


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


def test_safe_hold_inputs_are_finite_for_any_state():
    hold = SafeHold(P)
    rng = np.random.default_rng(3)
    hold.engage(np.zeros(12))
    for _ in range(200):
        x = rng.normal(scale=[5] * 3 + [1.4] * 3 + [3] * 6)
        u = hold.inputs(x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.asarray(P.tau_max))


# -- real processes over Zenoh -------------------------------------------------------------


def wait_for(pred, timeout: float, every: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(every)
    return False


def start_launch(tmp_path, *args):
    """launch.py as a real process; returns (popen, port, stderr file path)."""
    port = free_port()
    err_path = tmp_path / "launch.err"
    err = open(err_path, "w")  # noqa: SIM115 (closed by the caller's stop_launch)
    p = subprocess.Popen(launch_cmd(tmp_path / "run", port, *args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, text=True, start_new_session=True)
    p.err_file = err
    return p, port, err_path


def stop_launch(p) -> None:
    """Leave nothing running, whatever happened."""
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    p.err_file.close()


def position_errors(states) -> tuple[np.ndarray, np.ndarray]:
    """(t, |p - p_helix(t)|) of recorded states, against the helix formula itself."""
    t = np.array([s["t"] for s in states])
    pos = np.array([s["eta"][:3] for s in states])
    ref = HelixPath().position(t)
    return t, np.linalg.norm(pos - ref, axis=1)


def test_a_killed_agent_is_restarted_and_tracking_recovers(tmp_path):
    """Issue 5: SIGKILL of an agent 10 s into a 40 s real-time run: launch.py restarts it,
    the plant covers the gap, the run completes, and the RMS position error over the last
    10 s is within 3 cm."""
    p, port, err_path = start_launch(tmp_path, "--duration", "40", "--clock", "realtime")
    try:
        assert wait_for(lambda: "processes ready" in err_path.read_text(), 180), err_path.read_text()[-2000:]
        time.sleep(10.0)  # real time: sim time follows the wall clock
        old = agent_pid(port, "heave")
        assert old
        os.kill(old, signal.SIGKILL)
        assert wait_for(lambda: agent_pid(port, "heave") not in (None, old), 30)
        p.wait(120)
    finally:
        stop_launch(p)
    err = err_path.read_text()
    assert p.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    assert wait_no_processes(port) == []
    s = load_summary(tmp_path / "run")
    assert s["completed"] and s["steps"] == 400
    assert [(r["role"], r["attempt"], r["reason"]) for r in s["restarts"]] == [("heave", 1, "killed by SIGKILL")]
    assert 80 <= s["restarts"][0]["step"] <= 140
    run = read_run(tmp_path / "run")
    msgs = run.messages(valid_only=True)
    events = [m.data for m in msgs if m.topic.endswith("/event")]
    assert any(e["kind"] == "restart" and e["source"] == "launch" for e in events)
    states = sorted((m.data for m in msgs if m.topic.endswith("/state")), key=lambda x: x["seq"])
    assert [x["seq"] for x in states] == list(range(401))
    # the restarted heave agent's plans are applied again: plans of it after the restart
    k_restart = s["restarts"][0]["step"]
    assert any(m.data["seq"] > k_restart + 20 for m in msgs if m.topic.endswith("/plan/heave"))
    t, e = position_errors(states)
    last10 = e[t >= 30.0 - 1e-9]
    assert np.sqrt(np.mean(last10**2)) <= 0.03
    thrusts = [m.data for m in msgs if m.topic.endswith("/thrust")]
    assert all(np.all(np.isfinite(th["u_cmd"])) and np.all(np.abs(th["u_cmd"]) <= np.asarray(P.tau_max) + 1e-9) for th in thrusts)
