"""The results command: each row its own launch.py run, a failed or rolled-over row kept,
and the tree's generated tables exactly what the committed results file gives."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from e2e import ROOT

from analysis import results

COMMITTED = json.loads(results.COMMITTED.read_text()) if results.COMMITTED.exists() else None


def test_every_generated_table_in_the_tree_is_the_committed_results_file():
    """README.md and docs/ hold each table as the committed docs/results/results.json
    renders it (nothing is rerun): a figure edited by hand, or a results file committed
    without its tables, fails here."""
    assert COMMITTED is not None, "docs/results/results.json is missing"
    assert not COMMITTED["meta"]["quick"]
    seen = set()
    for rel in results.DOC_FILES:
        blocks = results.generated_blocks((ROOT / rel).read_text())
        assert blocks, f"{rel} has no generated table"
        for name, text in blocks.items():
            assert text == results.table(COMMITTED, name) + "\n", f"{rel}: table {name!r}"
            seen.add(name)
    assert seen == {"headline", "readme", "formulations", "conditions"}


def test_the_committed_results_have_every_row_with_its_command_date_and_conditions():
    assert [e["name"] for e in COMMITTED["rows"]] == [r.name for r in results.ROWS]
    for e in COMMITTED["rows"]:
        row = results.BY_NAME[e["name"]]
        assert e["command"] == row.command and e["conditions"] == row.conditions, e["name"]
        assert e["date"] and e["commit"] and e["status"] in ("completed", "rolled_over", "failed")
        assert e["figures"]["steps"] is not None or e["status"] != "completed"
    m = COMMITTED["meta"]["machine"]
    assert m["cores"] and m["cpu_reference"]["solve_ms"] > 0


def test_rows_run_as_their_own_commands_and_a_failed_or_rolled_over_one_is_kept(tmp_path):
    """Three real launch.py runs: the default (6 s), a top-heavy robot with slow thrusters
    (its centre of buoyancy 5 cm below the origin, the model's 2 cm above, a 0.1 s lag: it
    rolls over at 0.3 s) and a
    plant file that does not exist (exit 2 before anything starts). Each is in
    results.json and results.md with what happened."""
    lag = tmp_path / "top_heavy.toml"
    lag.write_text("z_B = 0.05\n[thrusters]\ntime_constant = 0.1\n")
    rows = [
        results.BY_NAME["default"],
        results.Row("rolls", "top-heavy", ("--plant-params", str(lag)), "lag", ("readme",)),
        results.Row("bad", "no such file", ("--plant-params", "nope.toml"), "-", ("readme",)),
    ]
    lines = []
    data = results.run_rows(rows, tmp_path / "out", quick=True, jobs=1, echo=lines.append)
    by = {e["name"]: e for e in data["rows"]}
    assert list(by) == ["default", "rolls", "bad"] and len(lines) == 3
    d = by["default"]
    assert d["status"] == "completed" and d["exit_code"] == 0 and d["figures"]["steps"] == 60
    assert d["command"] == "python launch.py --duration 6"
    # the robot starts at rest, the target from it: it joins the path within the 6 s
    assert 0.1 < d["figures"]["max_position_error_m"] < 0.3
    assert d["figures"]["joined_s"] is not None and d["figures"]["joined_s"] < 5.0
    r = by["rolls"]
    assert r["status"] == "rolled_over" and r["at_s"] is not None and r["at_s"] < 2.0, r
    assert "left the model's domain" in r["reason"] and r["exit_code"] != 0
    b = by["bad"]
    assert b["status"] == "failed" and b["exit_code"] == 2 and "nope.toml" in b["reason"]
    on_disk = json.loads((tmp_path / "out" / "results.json").read_text())
    assert on_disk["rows"] == data["rows"] and on_disk["meta"]["quick"] is True
    md = (tmp_path / "out" / "results.md").read_text()
    assert f"rolled over at t = {r['at_s']:g} s" in md and "failed: " in md
    assert "python launch.py --duration 6" in md and "joined the path" in md


def _entry(name, rms, status="completed", **extra):
    row = results.BY_NAME[name]
    figures = dict.fromkeys(results.FIGURES)
    figures.update(steps=400, rms_position_error_m=rms, max_position_error_m=2 * rms,
                   joined_s=3.6, joined_rms_position_error_m=rms / 10,
                   joined_max_position_error_m=rms / 5, join_bound_m=0.02)  # fmt: skip
    return {"name": name, "what": row.what, "command": row.command,
            "conditions": row.conditions, "tables": list(row.tables), "date": "2026-12-21",
            "commit": "abc", "exit_code": 0, "status": status, "wall_s": 1.0,
            "figures": figures, **extra}  # fmt: skip


def test_update_docs_merges_rows_and_rewrites_only_the_generated_blocks(tmp_path):
    old = {"meta": {"date": "d0", "quick": False}, "rows": [_entry("default", 0.05),
                                                           _entry("cmpc", 0.04)]}  # fmt: skip
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "results.json").write_text(json.dumps(old))
    begin, end = results.block("readme")
    fb, fe = results.block("formulations")
    cb, ce = results.block("conditions")
    (tmp_path / "README.md").write_text(f"# x\n\nbefore\n{begin}\nstale\n{end}\nafter\n")
    (tmp_path / "docs" / "results.md").write_text(f"{fb}\n{fe}\n")
    (tmp_path / "docs" / "conditions.md").write_text(f"text\n{cb}\nold\n{ce}\n")
    new = {
        "meta": {"date": "d1", "quick": False},
        "rows": [_entry("cmpc", 0.03), _entry("force", 0.01, "rolled_over", at_s=3.2)],
    }
    results.update_docs(new, root=tmp_path)
    merged = json.loads((tmp_path / "docs" / "results" / "results.json").read_text())
    assert [e["name"] for e in merged["rows"]] == ["default", "cmpc", "force"]
    assert merged["rows"][1]["figures"]["rms_position_error_m"] == 0.03  # replaced
    readme = (tmp_path / "README.md").read_text()
    assert readme.startswith("# x\n\nbefore\n") and readme.endswith(f"{end}\nafter\n")
    blocks = results.generated_blocks(readme)
    assert blocks["readme"] == results.table(merged, "readme") + "\n"
    assert "| 3 / 6 cm |" in blocks["readme"] and "rolled over at t = 3.2 s" in blocks["readme"]
    cond = results.generated_blocks((tmp_path / "docs" / "conditions.md").read_text())
    assert "rolled over" in cond["conditions"] and "stale" not in readme
    with pytest.raises(ValueError, match="quick"):
        results.update_docs({"meta": {"quick": True}, "rows": []}, root=tmp_path)


def test_outcome_names_a_roll_over_and_a_failure_in_one_line():
    roll = "launch.py: error: plant: attitude left the model's domain at t = 3.20 s (phi = 1.5)"
    assert results.outcome(1, "noise\n" + roll, None) == {
        "status": "rolled_over", "reason": roll, "at_s": 3.2}  # fmt: skip
    assert results.outcome(0, "", {"completed": True}) == {"status": "completed"}
    assert results.outcome(0, "", {"completed": False})["status"] == "failed"
    assert results.outcome(2, "launch.py: error: bad flag\n", None) == {
        "status": "failed", "reason": "launch.py: error: bad flag"}  # fmt: skip


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--jobs", "0"], "--jobs"),
        (["--rows", "default,nope"], "nope"),
        (["--update-docs", "--from", "missing.json"], "missing.json"),
        (["--from", "x.json"], "--update-docs"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    proc = subprocess.run([sys.executable, "launch.py", "results", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
