"""Run files: launch.py --config FILE.toml, and the run.toml every run writes beside its
recording, which repeats the run exactly."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import pytest
from e2e import ROOT, load_summary, run_launch

from common import runfile
from common.config import RunConfig
from common.control.settings import default_rounds
from common.recording.mcap_io import read_recording


def write(tmp_path, text: str, name: str = "run.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_a_written_run_file_reads_back_as_the_same_settings(tmp_path):
    cfg = RunConfig(
        duration=12.5, horizon=8, rounds=4, clock="realtime", quiet=True, robot="rov1",
        disturbance="paper", sensors="default",
    )  # fmt: skip
    text = runfile.dumps(cfg, runfile.provenance())
    assert RunConfig(**runfile.load(write(tmp_path, text))) == cfg.replace(out=None)
    data = tomllib.loads(text)
    assert "out" not in data and "mixing" not in data  # unset: left out, read as unset
    prov = data[runfile.PROVENANCE]
    assert prov["transformer-dmpc"] and prov["casadi"] and prov["python"]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("durtion = 3", "'durtion' is not a setting of a run file"),
        ('out = "x"', "give it as --out"),
        ("duration = -1", "duration"),
        ('clock = "fast"', "'fast' is not one of lockstep, realtime"),
        ('quiet = "yes"', "quiet: expected true or false"),
        ("horizon = [6, 8]", "horizon: expected a single value"),
        ("duration = ", "is not valid TOML"),
        ("[plant]\nmass = 3", "'plant' is not a setting"),
    ],
)
def test_a_bad_run_file_is_one_line_naming_the_setting(tmp_path, text, says):
    with pytest.raises(ValueError, match=says) as err:
        runfile.load(write(tmp_path, text))
    assert "\n" not in str(err.value)


def test_launch_refuses_a_bad_or_missing_run_file_in_one_line(tmp_path):
    for path, says in (
        (write(tmp_path, "duration = 0.01"), "duration"),
        (str(tmp_path / "none.toml"), "cannot read run file"),
    ):
        p = subprocess.run(
            [sys.executable, "launch.py", "--config", path, "--out", str(tmp_path / "r")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and says in p.stderr, p.stderr


def applied(out) -> dict:
    rec = read_recording(str(out / "run.mcap"))
    return {e.data["seq"]: e.data["u_cmd"] for e in rec.entries if e.topic.endswith("/thrust")}


def test_a_runs_own_run_toml_repeats_it_exactly(tmp_path):
    """A run from a run file with a flag beside it (the flag wins), then a second run from
    the first one's run.toml: the same settings, and the same applied thrust at every step
    (lockstep). The summary and the recording say how the run was made."""
    first, second = tmp_path / "first", tmp_path / "second"
    # settings beside the defaults that compile nothing new (a horizon of its own would
    # compile five agents' code on a fresh clone: 35 s of the suite)
    cfg_file = write(tmp_path, 'duration = 30\nround_tol = 0.02\nweights = "tuned"\n')
    for out, args in ((first, ["--config", cfg_file, "--duration", "4"]), (second, [])):
        p, _ = run_launch(out, *(args or ["--config", str(first / "run.toml")]))
        assert p.returncode == 0, p.stderr[-2000:]
    s1, s2 = load_summary(first), load_summary(second)
    assert s1["config"]["duration"] == 4.0 and s1["config"]["round_tol"] == 0.02
    assert {k: v for k, v in s1["config"].items() if k != "out"} == {
        k: v for k, v in s2["config"].items() if k != "out"
    }
    assert s1["effective"]["rounds"] == default_rounds("coop") and s1["provenance"]["casadi"]
    u1, u2 = applied(first), applied(second)
    assert len(u1) == 40 and u1 == u2
    meta = read_recording(str(first / "run.mcap")).metadata
    assert json.loads(meta["dmpc.run"]["provenance"])["python"]


@pytest.mark.parametrize("name", ["paper", "realistic", "csv_path"])
def test_the_example_run_files_are_valid_runs(name, monkeypatch):
    """examples/*.toml: each reads as a run file, and its run validates as launch.py's
    would (from the checkout's root, where their paths lead)."""
    from common.model.params import INITIAL_STATE
    from common.reference.path import check_path, load_path

    monkeypatch.chdir(ROOT)
    cfg = RunConfig(**runfile.load(str(ROOT / "examples" / f"{name}.toml"))).validate()
    if cfg.reference != "helix":
        check_path(load_path(cfg.reference), INITIAL_STATE[:3], cfg.duration)
