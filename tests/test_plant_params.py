"""The simulated robot is the real one, not the model: true parameters from a file, and
thrusters that lag their commands."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT

from common.control.registry import SUBSYSTEM_NAMES
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.model.plant_params import PlantParams, load_plant_params
from plant.core import PlantSimulator, lagged_thrusts, step

EXAMPLES = ROOT / "docs" / "examples"


def test_the_examples_load_and_keys_left_out_keep_the_nominal_value():
    nominal = RobotParams()
    heavy = load_plant_params(str(EXAMPLES / "heavier20.toml"))
    assert heavy.robot.m == pytest.approx(1.2 * nominal.m, rel=1e-4)
    assert heavy.robot.linear_damping[2] == pytest.approx(nominal.linear_damping[2] / 1.2, rel=1e-4)
    assert heavy.robot.z_B == nominal.z_B and heavy.robot.tau_max == nominal.tau_max
    assert heavy.time_constant == 0.0
    lag = load_plant_params(str(EXAMPLES / "thruster_lag.toml"))
    assert lag.robot == nominal and lag.time_constant == 0.05
    assert load_plant_params(None) == PlantParams()


@pytest.mark.parametrize(
    "text, message",
    [
        ("mass = 3.0\n", "unknown key 'mass'"),
        ("[thrusters]\nlag = 0.1\n", "unknown key 'thrusters.lag'"),
        ("added_mass = [1, 2, 3]\n", "added_mass must be a list of 6 numbers"),
        ("m = -1.0\n", "m must be positive"),
        ("Ix = 0\n", "Ix must be positive"),
        ("linear_damping = [1, 1, 1, 1, 1, -1]\n", "must be non-negative"),
        ("m = nan\n", "must be a finite number"),
        ("m = true\n", "must be a finite number"),
        ("[thrusters]\ntime_constant = -0.1\n", "must not be negative"),
        ("[thrusters]\nthrust_max = [45, 45, 0, 52, 52]\n", "must be positive numbers"),
        ("m = \n", "not valid TOML"),
    ],
)
def test_a_bad_file_is_a_one_line_error(tmp_path, text, message):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as exc:
        load_plant_params(str(f))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_launch_refuses_a_bad_file_before_starting_anything(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("m = -3\n")
    proc = subprocess.run(
        [sys.executable, "launch.py", "--plant-params", str(f), "--out", str(tmp_path / "run")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "m must be positive" in lines[0]
    assert not (tmp_path / "run").exists()


def test_the_thruster_lag_is_first_order_and_ideal_thrusters_follow_at_once():
    tc, n = 0.1, 10
    T, means = lagged_thrusts(np.zeros(5), np.full(5, 10.0), tc, DT, n)
    assert T == pytest.approx(10.0 * (1 - math.exp(-DT / tc)))  # 63 % after one time constant
    # the mean over the period is that of the exponential, not of its samples
    assert means.mean() == pytest.approx(10.0 * (1 - tc / DT * (1 - math.exp(-DT / tc))))
    T0, m0 = lagged_thrusts(np.ones(5), np.full(5, 10.0), 0.0, DT, n)
    assert np.all(T0 == 10.0) and np.all(m0 == 10.0)


def test_ideal_thrusters_integrate_exactly_as_the_held_force():
    p = RobotParams()
    sim = PlantSimulator(p, INITIAL_STATE, DT, 10)
    u5 = np.array([2.0, -1.0, 0.5, 0.3, -0.2])
    res = sim.step(u5, 0.0)
    x = step(p, INITIAL_STATE, res.allocation.tau, 0.0, DT, 10)
    assert np.array_equal(res.x_next, x)


def test_a_lagging_thruster_moves_the_robot_less_in_the_first_period():
    p = RobotParams()
    u5 = np.array([5.0, 0.0, 0.0, 0.0, 0.0])
    ideal = PlantSimulator(p, INITIAL_STATE, DT, 10).step(u5, 0.0)
    slow = PlantSimulator(p, INITIAL_STATE, DT, 10, time_constant=0.1)
    lagged = slow.step(u5, 0.0)
    assert 0 < lagged.x_next[6] < ideal.x_next[6]  # surge speed after one period
    assert lagged.allocation.tau[0] < ideal.allocation.tau[0]  # the mean force it gave
    assert np.all(np.abs(slow.thrusts) <= np.abs(ideal.allocation.thrusts) + 1e-12)


def test_a_heavier_robot_than_the_model_is_what_the_plant_simulates(tmp_path):
    """launch.py --plant-params: the plant flies the file's robot, the controllers keep the
    model; the recording says which. The ground truth is recorded every step (with ideal
    sensors it is what the controllers get), the summary's tracking is computed from it,
    and no process but the recorder subscribes to anything that holds it."""
    import zenoh

    from common.bus.keys import Keys, kind_of
    from common.recording.mcap_io import read_run

    out = tmp_path / "run"
    cmd = [sys.executable, "launch.py", "--plant-params", str(EXAMPLES / "heavier20.toml")]
    cmd += ["--estimator", "none", "--duration", "3", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["config"]["plant_params"].endswith("heavier20.toml") and s["steps"] == 30
    run = read_run(out)
    msgs = run.messages(valid_only=True)
    events = [m.data for m in msgs if kind_of(m.topic) == "event"]
    started = [e for e in events if e["kind"] == "started"]
    assert started[0]["data"]["plant_params"].endswith("heavier20.toml")
    config = json.loads(run.metadata["dmpc.run"]["config"])
    assert config["plant_params"].endswith("heavier20.toml")
    truth = {m.data["seq"]: m.data for m in msgs if kind_of(m.topic) == "truth"}
    state = {m.data["seq"]: m.data for m in msgs if kind_of(m.topic) == "state"}
    assert sorted(truth) == sorted(state) == list(range(31))
    assert all(
        truth[k]["eta"] == state[k]["eta"] and truth[k]["nu"] == state[k]["nu"] for k in truth
    )
    ready = {e["source"]: e["data"]["subscriptions"] for e in events if e["kind"] == "ready"}
    assert set(ready) == {"plant", "recorder", "planner", *SUBSYSTEM_NAMES}
    key = zenoh.KeyExpr(Keys().truth)
    readers = {
        r for r, subs in ready.items() if any(zenoh.KeyExpr(k).intersects(key) for k in subs)
    }
    assert readers == {"recorder"}, ready
