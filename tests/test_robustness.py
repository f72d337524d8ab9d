"""The robustness study: its model errors, its runs in process, its table and figure."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT

from analysis import robustness
from common.model.params import RobotParams


def test_a_mismatched_robot_differs_within_its_level_and_is_trimmed():
    p = RobotParams()
    for seed in range(20):
        q = robustness.mismatched(0.3, np.random.default_rng(seed)).robot
        for name in robustness.SCALARS:
            assert 0.7 <= getattr(q, name) / getattr(p, name) <= 1.3
        for name in robustness.VECTORS:
            r = np.asarray(getattr(q, name)) / np.asarray(getattr(p, name))
            assert np.all((0.7 <= r) & (r <= 1.3)) and len(set(np.round(r, 9))) > 1
        assert q.b / q.m == pytest.approx(p.b / p.m)  # buoyancy follows the mass
    assert robustness.mismatched(0.0, np.random.default_rng(1)).robot == p


def test_the_study_runs_every_cell_and_writes_its_table_and_figure(tmp_path, monkeypatch):
    """A reduced grid (CMPC and BSC, no error and 30 %, one seed, 12 s): every run is in
    the JSON and the table, the model-free cells track as the ideal runs do, and the
    figure is drawn."""
    monkeypatch.setattr(robustness, "CONTROLLERS", ("cmpc", "bsc"))
    monkeypatch.setattr(robustness, "MISMATCH", (0.0, 0.3))
    res = robustness.run_study(tmp_path, seeds=1, duration=12.0, jobs=2)
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert len(data["runs"]) == 2 * 2 * 2 * 2 == sum(r["runs"] for r in res["table"])
    by = {(r["controller"], r["mismatch"], r["sensors"], r["disturbance"]): r for r in data["runs"]}
    # no model error, ideal sensors, no disturbance: as the ideal world (0.03 cm CMPC)
    assert by[("cmpc", 0.0, "ideal", "none")]["rms_m"] < 0.001
    assert by[("bsc", 0.0, "ideal", "none")]["rms_m"] < 0.02
    md = (tmp_path / "robustness.md").read_text()
    assert md.count("\n| cmpc |") == 4 and md.count("\n| bsc |") == 4 and "±30 %" in md
    import matplotlib.image as mpimg

    img = mpimg.imread(str(tmp_path / "robustness.png"))
    assert img[..., :3].std() > 0.05


def test_bad_seeds_is_one_line_and_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "launch.py", "study", "--robustness", "--seeds", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--seeds" in lines[0], proc.stderr
