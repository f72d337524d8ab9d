"""CSV reference paths: validation with one-line errors, smooth interpolation, heading."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from paths import circle, weave, write_csv

from common.model.dynamics import dynamics_function
from common.model.params import INITIAL_STATE, RobotParams
from common.reference.path import CsvPath, HelixPath, PathError, check_path, kinematic_reference


def test_csv_path_interpolates_the_samples_smoothly(tmp_path):
    p = CsvPath(write_csv(tmp_path / "c.csv", circle, 30.0))
    t = np.linspace(0.3, 29.7, 300)
    pos, vel, acc = p.derivatives(t)
    assert_allclose(pos, circle(t), atol=1e-6)
    w = 0.5
    assert_allclose(
        vel[:, :2], np.stack([-0.2 * np.sin(w * t), 0.2 * np.cos(w * t)], axis=1), atol=1e-4
    )
    assert_allclose(np.linalg.norm(acc[:, :2], axis=1), 0.4 * w * w, atol=1e-3)


def test_csv_kinematic_reference_is_consistent_and_heading_continuous(tmp_path):
    p = CsvPath(write_csv(tmp_path / "w.csv", weave, 40.0))
    t = np.arange(0, 40.0, 0.1)
    eta, nu = kinematic_reference(p, t)
    assert np.all(np.abs(np.diff(eta[:, 5])) < 0.2)  # no 2 pi jumps
    f = dynamics_function(RobotParams())
    _, vel, _ = p.derivatives(t)
    for k in range(0, len(t), 37):
        xdot = np.asarray(f(np.concatenate([eta[k], nu[k]]), np.zeros(6))).ravel()
        assert_allclose(xdot[:3], vel[k], atol=1e-12)


def test_heading_of_a_circle_is_unwrapped(tmp_path):
    p = CsvPath(write_csv(tmp_path / "c.csv", circle, 60.0))
    t = np.arange(0, 60.0, 0.1)
    eta, _ = kinematic_reference(p, t)
    assert_allclose(eta[:, 5], math.pi / 2 + 0.5 * t, atol=1e-3)  # > 4 turns, continuous


@pytest.mark.parametrize(
    "content, needle",
    [
        ("", "empty"),
        ("a,b,c,d\n0,0.5,0,0\n", "header"),
        ("t,x,y,z\n0,0.5,0\n", "4 columns"),
        ("t,x,y,z\n0,0.5,0,0\n0.1,abc,0,0\n0.2,0.5,0,0\n0.3,0.5,0,0\n", "not a number"),
        ("t,x,y,z\n0,0.5,0,0\n0.1,nan,0,0\n0.2,0.5,0,0\n0.3,0.5,0,0\n", "non-finite"),
        ("t,x,y,z\n0,0.5,0,0\n0.1,0.5,0,0\n0.1,0.5,0,0\n0.2,0.5,0,0\n", "strictly increasing"),
        ("t,x,y,z\n0,0.5,0,0\n0.2,0.5,0,0\n0.1,0.5,0,0\n0.3,0.5,0,0\n", "strictly increasing"),
        ("t,x,y,z\n0,0.5,0,0\n0.5,0.5,0,0\n1.0,0.5,0,0\n1.5,0.5,0,0\n", "10 Hz"),
        ("t,x,y,z\n1,0.5,0,0\n1.1,0.5,0,0\n1.2,0.5,0,0\n1.3,0.5,0,0\n", "start at 0"),
        ("t,x,y,z\n0,0.5,0,0\n0.1,0.5,0,0\n", "at least 4"),
    ],
)
def test_malformed_csv_is_rejected_with_one_line(tmp_path, content, needle):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(PathError) as exc:
        CsvPath(f)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg


def test_missing_file_is_rejected(tmp_path):
    with pytest.raises(PathError, match="not found"):
        CsvPath(tmp_path / "nope.csv")


def test_path_away_from_start_or_too_short_is_an_error(tmp_path):
    far = CsvPath(write_csv(tmp_path / "far.csv", lambda t: circle(t) + [0.5, 0, 0], 30.0))
    with pytest.raises(PathError, match="starts 0.500 m"):
        check_path(far, INITIAL_STATE[:3], 20.0)
    short = CsvPath(write_csv(tmp_path / "short.csv", circle, 10.0))
    with pytest.raises(PathError, match="ends at 10 s"):
        check_path(short, INITIAL_STATE[:3], 20.0)
    check_path(HelixPath(), INITIAL_STATE[:3], 1000.0)  # the helix has no end
