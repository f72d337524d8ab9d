"""The phases study (bench/phases.py): its chatter measure, its bad input, and one short
case of the study, both MPCs on the heavier robot under the paper's force."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench.phases import chatter, table

ROOT = Path(__file__).resolve().parents[1]
LIMITS = np.array([10.0, 10.0, 2.0, 2.0, 2.0])


def test_chatter_counts_the_longest_run_of_sign_changes_over_a_tenth_of_the_limit():
    u = np.zeros((12, 5))
    u[:, 2] = [0.5, -0.5, 0.5, -0.5, 0.5, 0.1, -0.1, 0.1, -0.5, -0.5, 0.5, -0.5]
    # four changes in a row, then small moments (not counted), then two
    assert chatter(u, LIMITS) == 4
    u[:, 3] = [0.3 * (-1) ** i for i in range(12)]  # pitch: eleven in a row
    assert chatter(u, LIMITS) == 11
    assert chatter(np.zeros((5, 5)), LIMITS) == 0


def test_bad_input_is_one_line():
    for flags, says in (
        (["--robots", "light"], "--robots"),
        (["--controllers", "pd"], "--controllers"),
        (["--phases", "0"], "--phases"),
        (["--duration", "3"], "--duration"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "bench.phases", *flags], cwd=ROOT, capture_output=True,
            text=True, timeout=60,
        )  # fmt: skip
        assert p.returncode == 2 and says in p.stderr.strip().splitlines()[-1], p.stderr
        assert "Traceback" not in p.stderr


def test_one_phase_on_the_heavier_robot_both_mpcs_track_and_stay_upright(tmp_path):
    """Phase 0 of the paper's force, 12 s: neither MPC rolls over, neither chatters, and
    the DMPC's joined RMS is within 1.2 times the CMPC's (measured 2026-12-24: the whole
    study, docs/robustness.md)."""
    out = tmp_path / "phases"
    p = subprocess.run(
        [sys.executable, "-m", "bench.phases", "--phases", "1", "--robots", "heavier",
         "--duration", "12", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    record = json.loads((out / "phases.json").read_text())
    rows = record["figures"]["rows"]
    assert [r["controller"] for r in rows] == ["dmpc", "cmpc"]
    assert record["figures"]["rolled_over"] == 0
    for r in rows:
        assert r["rolled_over_s"] is None and r["steps"] == 121
        assert r["joined_s"] is not None and r["joined_s"] < 5.0, r
        assert r["chatter_steps"] < 5, r
    d, c = (r["joined"]["rms_m"] for r in rows)
    print(f"\njoined RMS: DMPC {100 * d:.3f} cm, CMPC {100 * c:.3f} cm")
    assert d <= 1.2 * c, (d, c)
    assert table(rows) in p.stdout
