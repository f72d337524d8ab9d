"""The robustness study: its model errors, its runs in process (every one counted, a
failed one too), its table from its JSON alone, the doc's table, and its figure."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT

from analysis import robustness
from common.model.params import RobotParams
from common.tracking import JOIN_BOUND_M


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


def _run(cell: dict, failed_at: float | None = None, rms=0.01, joined_s=5.0, joined=0.001):
    """A run of robustness.json's ``runs`` (only the fields the cells read)."""
    failed = failed_at is not None
    after = joined if joined_s is not None else None
    return dict(
        cell,
        failed=failed,
        failed_at_s=failed_at,
        reason=f"attitude left the model's domain at t = {failed_at:.2f} s" if failed else None,
        whole={"rms_m": rms, "max_m": 2 * rms, "mean_m": rms},
        joined_s=joined_s,
        joined={"rms_m": after, "max_m": after, "mean_m": after},
    )


CELL = {"controller": "dmpc", "sensors": "ideal", "disturbance": "none", "mismatch": 0.3}


def test_a_cells_percentiles_count_every_run_a_failed_one_worst():
    """Ten runs, one rolled over: the 90th percentile falls on it; two of three tracked
    runs and a failed one: the median is the worse tracked run, not the tracked runs'."""
    runs = [_run(CELL, rms=0.01 * (k + 1), joined=0.001 * (k + 1)) for k in range(9)]
    runs.append(_run(CELL, failed_at=9.5))
    [c] = robustness.aggregate(runs)
    assert (c["runs"], c["failed"], c["never_joined"]) == (10, 1, 0)
    assert c["whole"]["p50_m"] == pytest.approx(0.055)  # 5th and 6th of ten, not of nine
    assert c["whole"]["p90_m"] == robustness.FAILED == "rolled over"
    assert c["joined"]["p90_m"] == robustness.FAILED
    [c] = robustness.aggregate([_run(CELL, rms=0.01), _run(CELL, 3.0), _run(CELL, rms=0.02)])
    assert c["whole"]["p50_m"] == 0.02 and c["whole"]["p90_m"] == robustness.FAILED
    # with every run tracked, numpy's percentiles
    v = [0.3, 0.1, 0.7, 0.2]
    for q in (50, 90):
        assert robustness.percentile(v, q) == pytest.approx(np.percentile(v, q))


def test_a_run_that_never_joined_ranks_above_the_joined_and_below_a_failed_one():
    runs = [_run(CELL, joined=0.001), _run(CELL, joined_s=None), _run(CELL, 4.0)]
    [c] = robustness.aggregate(runs)
    assert (c["failed"], c["never_joined"]) == (1, 1)
    assert c["joined"]["p50_m"] == robustness.NEVER_JOINED
    assert c["joined"]["p90_m"] == robustness.FAILED
    assert c["whole"]["p50_m"] == 0.01  # tracked: its whole-run figure counts


def _data(runs: list[dict]) -> dict:
    meta = {"seeds": 1, "duration_s": 40.0, "wall_s": 60.0, "jobs": 2, "date": "2026-12-21",
            "commit": "abc", "join_bound_m": JOIN_BOUND_M, "grid": robustness.grid()}  # fmt: skip
    return {"format": robustness.FORMAT, "meta": meta, "runs": runs}


def test_the_table_renders_from_the_json_alone(tmp_path):
    """``table_markdown`` of a results file, a cell with a roll-over named so; and the doc's
    block between the markers is rewritten to it, and only it."""
    runs = [_run(CELL, rms=0.0123, joined=0.0004), _run(dict(CELL, mismatch=0.2), 7.25)]
    data = _data(runs)
    text = robustness.table_markdown(json.loads(json.dumps(data)))
    row = next(line for line in text.splitlines() if line.startswith("| dmpc | ideal | none |"))
    assert row.split(" | ")[3:] == [
        "-",
        "-",
        "whole rolled over / rolled over; joined rolled over / rolled over; 1 of 1 rolled over",
        "whole 1.23 / 1.23; joined 0.04 / 0.04; 0 of 1 rolled over |",
    ]
    assert text.count("\n| ") == 2  # the header and the one row with runs
    # with the CMPC in a cell too: the DMPC / CMPC ratio of their joined medians
    both = runs + [_run(dict(CELL, controller="cmpc"), rms=0.01, joined=0.0002)]
    ratios = robustness.table_markdown(_data(both)).split("DMPC / CMPC", 1)[1]
    assert "| ideal | none | - | - | - | 2.00 |" in ratios, ratios
    with pytest.raises(ValueError):
        robustness.table_markdown({"seeds": 10, "runs": []})  # the old format
    results = tmp_path / "robustness.json"
    doc = tmp_path / "page.md"
    begin, end = robustness.BEGIN, robustness.END
    doc.write_text(f"# page\n\n{begin}\nold\n{end}\n\nafter\n")
    assert robustness.sync_doc(doc, results)  # no results yet: the pending note
    assert robustness.doc_block(doc.read_text()) == robustness.PENDING
    results.write_text(json.dumps(data))
    assert robustness.sync_doc(doc, results) and not robustness.sync_doc(doc, results)
    assert doc.read_text() == f"# page\n\n{begin}\n{text}{end}\n\nafter\n"


def test_the_docs_table_is_the_committed_results():
    """docs/robustness.md's table is ``table_markdown`` of the committed
    docs/results/robustness/robustness.json (the pending note while there is none);
    ``python -m analysis.robustness`` rewrites it."""
    assert robustness.doc_block(robustness.DOC.read_text()) == robustness.doc_table()


def test_the_study_runs_every_cell_and_counts_the_runs_that_fail(tmp_path, monkeypatch):
    """A reduced grid (CMPC and BSC, no error and 30 %, one seed, 12 s), the plant forced
    to fail 2 s into every run on a mismatched robot: every run is in the JSON, each failed
    one with its time and reason, its cell counts it and its percentiles are "rolled
    over"; the model-free runs track; the table is the JSON's and the figure is drawn."""
    from plant import core

    nominal, real = RobotParams(), core.PlantSimulator.step

    def step(self, u5, t):
        if self.params != nominal and t >= 2.0 - 1e-9:
            raise core.PlantError(f"attitude left the model's domain at t = {t:.2f} s (forced)")
        return real(self, u5, t)

    monkeypatch.setattr(core.PlantSimulator, "step", step)  # the workers are forked
    monkeypatch.setattr(robustness, "CONTROLLERS", ("cmpc", "bsc"))
    monkeypatch.setattr(robustness, "MISMATCH", (0.0, 0.3))
    res = robustness.run_study(tmp_path, seeds=1, duration=12.0, jobs=2)
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert data == res and data["format"] == robustness.FORMAT
    assert data["meta"]["join_bound_m"] == JOIN_BOUND_M and data["meta"]["wall_s"] > 0
    assert len(data["runs"]) == 2 * 2 * 2 * 2 == sum(c["runs"] for c in data["cells"])
    assert data["cells"] == robustness.aggregate(data["runs"], data["meta"]["grid"])
    for r in data["runs"]:
        if r["mismatch"] == 0.3:
            # forced at 2 s, or earlier by itself (a 30 % robot with lagging thrusters)
            assert r["failed"] and r["failed_at_s"] <= 2.0, r
            assert "attitude left the model's domain" in r["reason"], r
            assert r["steps"] == round(10 * r["failed_at_s"]) + 1  # the steps flown
            assert r["whole"]["rms_m"] is not None
        else:
            assert not r["failed"] and r["failed_at_s"] is None and r["reason"] is None
            assert r["steps"] == 121
    for c in data["cells"]:
        assert c["failed"] == (c["mismatch"] == 0.3)
        if c["failed"]:
            assert c["whole"] == c["joined"] == {"p50_m": "rolled over", "p90_m": "rolled over"}
    by = {(r["controller"], r["mismatch"], r["sensors"], r["disturbance"]): r for r in data["runs"]}
    # no model error, ideal sensors, no disturbance: on the path within seconds (measured,
    # 2026-12-21: the CMPC joins within 5 cm at 3.4 s, 0.57 cm RMS from then to 12 s, the
    # last of the start from rest included: 4.1 cm at 3.4 s)
    cmpc, bsc = by[("cmpc", 0.0, "ideal", "none")], by[("bsc", 0.0, "ideal", "none")]
    assert cmpc["joined_s"] < 6.0 and cmpc["joined"]["rms_m"] < 0.012
    assert bsc["joined_s"] is not None and bsc["joined"]["max_m"] < JOIN_BOUND_M
    assert cmpc["whole"]["max_m"] > cmpc["joined"]["max_m"]  # the start is in the whole run
    md = (tmp_path / "robustness.md").read_text()
    assert md.endswith(robustness.table_markdown(data))
    assert md.count("\n| cmpc |") == 4 and md.count("\n| bsc |") == 4 and "±30 %" in md
    assert md.count("1 of 1 rolled over") == 8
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
