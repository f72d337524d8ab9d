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


_SOLVE_INTO = """
import sys
from common.model.params import INITIAL_STATE, RobotParams
from common.reference.feasible import solve_feasible_reference
from common.reference.path import HelixPath
fr = solve_feasible_reference(RobotParams(), HelixPath(), INITIAL_STATE, 0.1, 30,
                              cache_dir=sys.argv[1])
print(fr.status)
"""


def test_two_runs_writing_the_cache_at_once_leave_one_whole_file(tmp_path):
    """Two processes solving the same target into one cache directory at once: both
    succeed, one whole file is left under the key, no temporary file beside it, and a
    third run reads it."""
    import subprocess
    import sys

    from e2e import ROOT

    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _SOLVE_INTO, str(tmp_path)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    files = sorted(f.name for f in tmp_path.iterdir())
    assert len(files) == 1 and files[0].endswith(".npz"), files
    third = subprocess.run(
        [sys.executable, "-c", _SOLVE_INTO, str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert third.stdout.strip() == "cached", third


def test_a_cache_file_cut_short_is_a_miss_not_an_error(tmp_path):
    """A cached target that is not whole (a crash mid-write with an older writer, a full
    disk) is solved again and rewritten, not loaded."""
    from common.model.params import INITIAL_STATE, RobotParams
    from common.reference.feasible import (
        FeasibleSettings,
        _cache_file,
        solve_feasible_reference,
    )
    from common.reference.path import HelixPath

    P, path, fs = RobotParams(), HelixPath(), FeasibleSettings()
    pos = path.derivatives(np.arange(31) * 0.1)[0]
    key = _cache_file(P, pos, INITIAL_STATE, 0.1, fs, tmp_path)
    key.write_bytes(b"PK\x03\x04 cut short")
    fr = solve_feasible_reference(P, path, INITIAL_STATE, 0.1, 30, fs, cache_dir=tmp_path)
    assert fr.status == "Solve_Succeeded"
    again = solve_feasible_reference(P, path, INITIAL_STATE, 0.1, 30, fs, cache_dir=tmp_path)
    assert again.status == "cached" and np.allclose(again.x, fr.x)
