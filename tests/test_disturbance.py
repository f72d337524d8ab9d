"""What the environment does to the robot: named forces, a CSV of forces, a current."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT

from common.model.disturbance import make_disturbance, paper_disturbance
from common.model.dynamics import rotation_matrix
from common.model.params import DT, INITIAL_STATE, RobotParams
from plant.core import PlantSimulator, relative_to_oil


def test_named_disturbances_are_the_papers_and_none():
    assert np.all(make_disturbance("none").force(3.0) == 0)
    assert np.array_equal(make_disturbance("paper").force(1.3), paper_disturbance(1.3))
    assert make_disturbance(None).spec == "none"


def test_a_csv_is_interpolated_linearly_and_held_at_its_ends(tmp_path):
    f = tmp_path / "w.csv"
    f.write_text("t,X,Y,Z,K,M,N\n1,0,0,0,0,0,0\n3,2,4,-2,0.2,0,1\n")
    force = make_disturbance(str(f)).force
    assert np.allclose(force(2.0), [1, 2, -1, 0.1, 0, 0.5])
    assert np.allclose(force(0.0), 0) and np.allclose(force(10.0), [2, 4, -2, 0.2, 0, 1])


@pytest.mark.parametrize(
    "content, message",
    [
        ("t,X,Y,Z\n0,1,2,3\n", "the header must be t,X,Y,Z,K,M,N"),
        ("t,X,Y,Z,K,M,N\n", "at least one row"),
        ("t,X,Y,Z,K,M,N\n0,1,2,3,4,5,x\n", "every value must be a number"),
        ("t,X,Y,Z,K,M,N\n0,1,2,3,4,5,6\n0,1,2,3,4,5,6\n", "strictly increase"),
        ("t,X,Y,Z,K,M,N\n0,1,2,3,4,5,nan\n", "finite"),
        ("t,X,Y,Z,K,M,N\n0,1,2,3,4,5\n", "at least one row of 7"),
    ],
)
def test_a_bad_csv_is_a_one_line_error(tmp_path, content, message):
    f = tmp_path / "w.csv"
    f.write_text(content)
    with pytest.raises(ValueError) as exc:
        make_disturbance(str(f))
    assert message in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "spec", ["current:1,2", "current:a,b,c", "current:0,0,nan", "current:20,0,0", "wind", "x.txt"]
)
def test_a_bad_spec_is_refused_by_launch_with_one_line(spec, tmp_path):
    proc = subprocess.run(
        [sys.executable, "launch.py", "--disturbance", spec, "--out", str(tmp_path / "r")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--disturbance" in lines[0], lines
    assert not (tmp_path / "r").exists()


def test_the_relative_velocity_round_trips():
    x = np.array(INITIAL_STATE, dtype=float)
    x[3:6] = [0.2, -0.1, 1.0]
    x[6:9] = [0.3, 0.1, -0.05]
    vc = np.array([0.05, -0.05, 0.02])
    xr = relative_to_oil(x, vc)
    assert np.allclose(xr[6:9], x[6:9] - rotation_matrix(*x[3:6]).T @ vc)
    assert np.allclose(relative_to_oil(xr, -vc), x)


def test_an_unpowered_robot_is_carried_by_the_current():
    """No thrust: the oil's velocity, reached through the damping, carries the robot; its
    velocity relative to the oil goes to zero (what the model's damping acts on)."""
    vc = np.array([0.05, -0.05, 0.02])
    p = RobotParams()
    sim = PlantSimulator(p, INITIAL_STATE, DT, 10, "current:0.05,-0.05,0.02")
    still = PlantSimulator(p, INITIAL_STATE, DT, 10)
    for k in range(300):
        sim.step(np.zeros(5), k * DT)
        still.step(np.zeros(5), k * DT)
    drift = (sim.x[:3] - still.x[:3]) / (300 * DT)
    assert np.allclose(drift, vc, atol=0.006)  # its mean velocity over 30 s, close to the oil's
    world_velocity = rotation_matrix(*sim.x[3:6]) @ sim.x[6:9]
    assert np.allclose(world_velocity, vc, atol=2e-3)  # by then it moves with the oil
