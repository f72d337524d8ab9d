"""Bad input on the command line: one line on stderr, exit code 2, no traceback, and
nothing started (the checks run before any process is spawned)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(args, timeout=60):
    return subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_one_line_error(proc, needle):
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert needle in lines[0], lines[0]


def test_missing_reference_file(tmp_path):
    assert_one_line_error(
        run(["--reference", str(tmp_path / "none.csv"), "--out", str(tmp_path / "r")]), "not found"
    )


def test_malformed_csv(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("t,x,y\n0,0.5,0\n")
    assert_one_line_error(run(["--reference", str(f), "--out", str(tmp_path / "r")]), "header")


def test_non_monotonic_csv(tmp_path):
    f = tmp_path / "nm.csv"
    f.write_text("t,x,y,z\n0,0.5,0,0\n0.1,0.5,0,0\n0.05,0.5,0,0\n0.2,0.5,0,0\n")
    assert_one_line_error(
        run(["--reference", str(f), "--out", str(tmp_path / "r")]), "strictly increasing"
    )


def test_csv_that_ends_before_the_duration(tmp_path):
    f = tmp_path / "short.csv"
    f.write_text("t,x,y,z\n" + "".join(f"{k / 10:.1f},0.5,0,{k / 1000:.3f}\n" for k in range(51)))
    assert_one_line_error(
        run(["--reference", str(f), "--duration", "20", "--out", str(tmp_path / "r")]),
        "ends at 5 s",
    )


@pytest.mark.parametrize("value", ["-5", "0", "nan", "abc"])
def test_bad_duration(value, tmp_path):
    assert_one_line_error(run(["--duration", value, "--out", str(tmp_path / "r")]), "--duration")


def test_unknown_controller(tmp_path):
    assert_one_line_error(
        run(["--controller", "pid", "--out", str(tmp_path / "r")]), "--controller"
    )


@pytest.mark.parametrize(
    "flag, value",
    [
        ("--rounds", "0"),
        ("--mixing", "1.5"),
        ("--horizon", "-1"),
        ("--dmpc", "x"),
        ("--robot", "a/b"),
        ("--listen", "nonsense"),
        ("--rt-priority", "-1"),
        ("--rt-priority", "100"),
        ("--priorities", "max"),
    ],
)
def test_other_bad_flags(flag, value, tmp_path):
    proc = run([flag, value, "--out", str(tmp_path / "r")])
    assert_one_line_error(proc, "error")


def test_rt_priority_without_the_tiers_is_refused_before_anything_starts(tmp_path):
    proc = run(["--rt-priority", "10", "--priorities", "off", "--out", str(tmp_path / "r")])
    assert_one_line_error(proc, "--rt-priority needs --priorities on")
    assert not (tmp_path / "r").exists()


def test_help_explains_the_flags():
    proc = run(["--help"])
    assert proc.returncode == 0
    for flag in (
        "--controller",
        "--dmpc",
        "--rounds",
        "--mixing",
        "--reference",
        "--duration",
        "--horizon",
        "--disturbance",
        "--clock",
        "--out",
        "--robot",
        "--listen",
        "--connect",
        "--zenoh-config",
        "--priorities",
        "--rt-priority",
    ):
        assert flag in proc.stdout


@pytest.mark.parametrize("module, role", [("agents", "sway"), ("plant", "boat")])
def test_process_entry_points_reject_bad_roles(module, role):
    proc = subprocess.run(
        [sys.executable, "-m", module, role], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len([line for line in proc.stderr.splitlines() if line.strip()]) == 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["agents", "pd"], "not a controller of --controller dmpc"),
        (["agents", "heave", "--controller", "cmpc"], "not a controller of --controller cmpc"),
        (["agents", "heave", "--horizon", "0"], "--horizon"),
        (["plant", "plant", "--deadline", "2"], "--deadline"),
    ],
)
def test_a_process_started_by_hand_refuses_settings_that_do_not_fit(argv, message):
    """A controller not of the run's scheme would publish plans no one takes: refused,
    one line, exit 2, before it builds anything or joins the bus."""
    proc = subprocess.run(
        [sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr


def test_the_command_names_every_subcommand_and_refuses_an_unknown_one():
    """transformer-dmpc (supervisor.cli.main): --help lists the subcommands, --version says
    the package's, an unknown subcommand is one line and exit 2."""
    from supervisor.cli import COMMANDS

    def cli(*args):
        code = f"from supervisor.cli import main; main({list(args)!r})"
        return subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
        )

    helped = cli("--help")
    assert helped.returncode == 0 and all(name in helped.stdout for name in COMMANDS)
    assert cli("--version").stdout.startswith("transformer-dmpc ")
    bad = cli("fly")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "invalid choice: 'fly'" in bad.stderr
    for name in COMMANDS:
        assert cli(name, "--help").returncode == 0, name
