"""The docs' benchmark tables are exactly what the benchmarks' committed results files
(docs/results/bench/NAME.json, each written by its bench's own command) give, and every
such file says when, at which commit, with which command and under which conditions it was
measured. Nothing is rerun here."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from e2e import ROOT

from analysis import bench_tables
from bench.record import REQUIRED

COMMITTED = bench_tables.committed()


def test_every_bench_block_in_the_tree_is_what_the_committed_files_give():
    """A figure edited by hand in a bench block, or a results file committed without its
    tables, fails here; every block of BLOCKS (and the summary) is somewhere in the docs."""
    seen = set()
    for rel in bench_tables.DOC_FILES:
        for name, text in bench_tables.blocks((ROOT / rel).read_text()).items():
            assert text == bench_tables.render(name, COMMITTED) + "\n", f"{rel}: block {name!r}"
            seen.add(name)
    assert seen == {"summary", *bench_tables.BLOCKS}


@pytest.mark.parametrize("name", list(bench_tables.FILES))
def test_each_committed_file_has_its_date_commit_command_and_conditions(name):
    assert name in COMMITTED, f"docs/results/bench/{name}.json is missing"
    r = COMMITTED[name]
    bench_tables.check(name, r)  # raises on a missing field, a wrong bench, a quick run
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", r["date"]), r["date"]
    assert r["commit"] != "unknown" and re.fullmatch(r"[0-9a-f]{7,40}\+?", r["commit"])
    assert r["command"].startswith(f"python -m bench.{bench_tables.FILES[name]}"), r["command"]
    assert len(r["conditions"]) > 20
    m = r["machine"]
    assert m["cores"] and m["python"] and m["processor"] and m["packages"]["casadi"]
    assert m["cpu_reference"]["solve_ms"] > 0 and m["cpu_reference"]["python_ms"] > 0


@pytest.mark.parametrize("key", REQUIRED)
def test_a_file_without_a_required_field_is_refused(key):
    record = dict(COMMITTED["join"])
    del record[key]
    with pytest.raises(ValueError, match=key):
        bench_tables.check("join", record)
    record = dict(COMMITTED["join"], **{key: ""})
    with pytest.raises(ValueError, match=key):
        bench_tables.check("join", record)


def test_a_quick_run_or_another_benchs_file_is_refused():
    with pytest.raises(ValueError, match="quick"):
        bench_tables.check("speed", dict(COMMITTED["speed"], mode="quick"))
    with pytest.raises(ValueError, match="bench.join"):
        bench_tables.check("speed", COMMITTED["join"])
    with pytest.raises(ValueError, match="unknown"):
        bench_tables.check("nope", COMMITTED["join"])


def test_update_docs_copies_the_file_and_rewrites_only_the_blocks(tmp_path):
    record = dict(COMMITTED["join"], date="2030-01-01 00:00 UTC", commit="abcdef1")
    record["figures"] = dict(record["figures"])
    record["figures"]["rows"] = [dict(record["figures"]["rows"][0], joined_s=9.87)]
    src = tmp_path / "out" / "join.json"
    src.parent.mkdir()
    src.write_text(json.dumps(record))
    begin, end = bench_tables.marker("join")
    doc = tmp_path / "docs" / "results.md"
    doc.parent.mkdir()
    doc.write_text(f"# x\n\nbefore\n{begin}\nstale 3.4 s\n{end}\nafter\n")
    files = bench_tables.parse_files([str(src)])
    changed = bench_tables.update_docs(files, root=tmp_path)
    committed = tmp_path / "docs" / "results" / "bench" / "join.json"
    assert committed in changed and doc in changed
    assert json.loads(committed.read_text()) == record
    text = doc.read_text()
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{end}\nafter\n")
    block = bench_tables.blocks(text)["join"]
    assert "| 9.9 s |" in block and "stale" not in block
    assert "2030-01-01 00:00 UTC" in block and "`abcdef1`" in block
    assert record["command"] in block


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--bench"], "--update-docs"),
        (["--update-docs", "--bench", "missing.json"], "missing.json"),
        (["--update-docs", "--bench", "nope=docs/results/bench/join.json"], "nope"),
        (["--update-docs", "--bench", "speed=docs/results/bench/join.json"], "bench.join"),
        (["--update-docs", "--bench", "docs/results/results.json"], "no bench"),
    ],
)
def test_bad_bench_input_is_one_line_and_exit_2(args, needle):
    proc = subprocess.run([sys.executable, "launch.py", "results", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
