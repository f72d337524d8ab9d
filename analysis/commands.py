"""launch.py's analysis commands: ``study`` (the paper's experiments, then the report) and
``report`` (the paper's figures and Table 2 from recordings alone)."""

from __future__ import annotations

import datetime as _dt
import subprocess
import sys
import time
from pathlib import Path

from common.config import RunConfig
from common.process import priority
from common.process.cli import Parser, int_in, positive_float

ROOT = Path(__file__).resolve().parents[1]
#: the paper's experiments: (scheme, disturbance, horizon)
STUDY = [
    ("dmpc", "none", 6),
    ("cmpc", "none", 6),
    ("bsc", "none", 6),
    ("dmpc", "paper", 6),
    ("cmpc", "paper", 6),
    ("bsc", "paper", 6),
    ("dmpc", "none", 1),
    ("dmpc", "none", 3),
    ("dmpc", "none", 10),
]


def study_parser() -> Parser:
    ap = Parser(
        prog="launch.py study",
        description="Run the paper's experiments ({DMPC, CMPC, BSC} x {no disturbance, the "
        "paper's}, DMPC with N in {1, 3, 6, 10}), each a recorded run, then write the report "
        "from the recordings.",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="study directory (default runs/study-<timestamp>); with --robustness, "
        "docs/results/robustness is the committed results: the study writes its "
        "robustness.json there and rewrites docs/robustness.md's table from it",
    )
    ap.add_argument(
        "--robustness",
        action="store_true",
        help="instead: the robustness study, DMPC, CMPC and BSC over random model errors of "
        "0-30 %%, ideal and default sensors, no disturbance and the paper's (in process, "
        "analysis/robustness.py; about 15 min here at 10 seeds)",
    )
    ap.add_argument(
        "--seeds",
        type=int_in(1, 1000),
        default=10,
        help="robustness: runs per cell, each its own model error and noise (default 10)",
    )
    ap.add_argument(
        "--jobs",
        type=int_in(1, 64),
        default=2,
        help="robustness: runs at a time (default 2)",
    )
    ap.add_argument(
        "--duration",
        type=positive_float,
        default=RunConfig.duration,
        help=f"simulated time of each run, s (default {RunConfig.duration:g})",
    )
    return ap


def study(args) -> int:
    """Each experiment a launch.py run (one already recorded is kept), then the report."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = (Path(args.out) if args.out else Path("runs") / f"study-{stamp}").absolute()
    out.mkdir(parents=True, exist_ok=True)
    if args.robustness:
        from analysis.robustness import run_study

        run_study(out, args.seeds, args.duration, args.jobs)
        print(f"robustness: {out / 'robustness.md'}", flush=True)
        return 0
    mcaps, t0 = [], time.monotonic()
    for i, (ctrl, dist, N) in enumerate(STUDY, 1):
        name = f"{ctrl}-{dist}-N{N}"
        run_dir = out / name
        print(f"[study] {i}/{len(STUDY)} {name} ... ", end="", file=sys.stderr, flush=True)
        if (run_dir / "run.mcap").exists():
            print("recorded already, kept", file=sys.stderr, flush=True)
        else:
            code = run_one(ctrl, dist, N, args.duration, run_dir)
            print(f"{code[1]}  ({time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)
            if code[0] == 2:  # bad input: nothing ran
                return 2
        if (run_dir / "run.mcap").exists():
            mcaps.append(str(run_dir / "run.mcap"))
    from analysis.report import write_report

    print(f"report: {write_report(mcaps, out / 'report')}", flush=True)
    return 0


def run_one(ctrl: str, dist: str, N: int, duration: float, run_dir: Path) -> tuple[int, str]:
    """One recorded run; (exit code, 'ok' or the reason)."""
    cmd = [sys.executable, str(ROOT / "launch.py"), "--controller", ctrl]
    cmd += ["--disturbance", dist, "--horizon", str(N), "--duration", str(duration)]
    # sensors ideal; with the disturbance, the estimator runs (--estimator auto)
    cmd += ["--out", str(run_dir), "--quiet"]
    proc = subprocess.run(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    if proc.returncode == 0:
        return 0, "ok"
    last = [line for line in proc.stderr.splitlines() if line.startswith("launch.py:")]
    return proc.returncode, f"exit {proc.returncode}: {last[-1] if last else ''}"


def report_parser() -> Parser:
    ap = Parser(
        prog="launch.py report",
        description="Draw the paper's figures (3-8) and Table 2 from MCAP recordings alone, "
        "with report.md. Each RUN is one run: a run directory (all its segments: run.mcap, "
        "run-2.mcap, ...) or an MCAP file X.mcap (read with the X-<n>.mcap beside it); a "
        "segment whose recorder was killed is read up to its last flushed chunk.",
    )
    ap.add_argument(
        "mcaps", nargs="+", metavar="RUN", help="run directory or MCAP file (finished or not)"
    )
    ap.add_argument("--out", required=True, help="directory for the figures and report.md")
    return ap


def report(args) -> int:
    from common.recording.mcap_io import run_segments

    priority.lower_to(priority.BACKGROUND_NICE)  # never the running controllers' CPU
    from analysis.report import write_report

    for m in args.mcaps:
        if not run_segments(m):
            raise ValueError(f"recording not found: {m}")
    print(f"report: {write_report(args.mcaps, args.out)}", flush=True)
    return 0
