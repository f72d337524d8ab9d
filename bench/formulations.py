"""Compare DMPC formulations, weights and targets, each a full launch.py run across
processes, measured the same way (RMS position error over t >= 10 s against the path,
from the recording).

    python -m bench.formulations --duration 40 --out runs/formulations

Prints a Markdown table and writes it as JSON beside the runs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CONFIGS = [
    ("default: coop, 3 rounds, alpha 0.5, tuned weights, feasible target", []),
    (
        "paper's scheme exactly: paper formulation, paper weights, kinematic reference",
        ["--dmpc", "paper", "--weights", "paper", "--target", "kinematic"],
    ),
    (
        "paper formulation, paper weights, feasible target",
        ["--dmpc", "paper", "--weights", "paper"],
    ),
    ("paper formulation, tuned weights, feasible target", ["--dmpc", "paper"]),
    (
        "coop, 3 rounds, paper weights, kinematic reference",
        ["--weights", "paper", "--target", "kinematic"],
    ),
    ("coop, 1 round, alpha 1, tuned weights, feasible target", ["--rounds", "1", "--mixing", "1"]),
]


def _parse_args() -> argparse.Namespace:
    """The command line: --duration, --out, --only."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--out", default=str(ROOT / "runs" / "formulations"))
    ap.add_argument("--only", type=int, nargs="*", help="indices of the configurations to run")
    return ap.parse_args()


def _run_config(name: str, flags: list[str], run_dir: Path, duration: float) -> dict:
    """One configuration as a ``launch.py --quiet`` run into run_dir; its row of the table."""
    cmd = [
        sys.executable,
        str(ROOT / "launch.py"),
        "--duration",
        str(duration),
        "--out",
        str(run_dir),
        "--quiet",
        *flags,
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    summary = (
        json.loads((run_dir / "summary.json").read_text())
        if (run_dir / "summary.json").exists()
        else {}
    )
    err = proc.stderr.strip().splitlines()[-1] if proc.returncode else ""
    return {
        "config": name,
        "flags": " ".join(flags) or "(defaults)",
        "exit": proc.returncode,
        "error": err,
        **{
            k: summary.get(k)
            for k in ("rms_position_error_m", "max_position_error_m", "steps", "step_latency_ms")
        },
    }


def _cm(v) -> str:
    """A distance in m as "x.xx cm" ("-" for None)."""
    return "-" if v is None else f"{v * 100:.2f} cm"


def _print_table(rows: list[dict]) -> None:
    """The rows as a Markdown table on stdout."""
    print("| configuration | flags | RMS error (t >= 10 s) | max error | steps | outcome |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        rms = _cm(r["rms_position_error_m"])
        mx = _cm(r["max_position_error_m"])
        outcome = "completed" if r["exit"] == 0 else f"failed: {r['error']}"
        print(f"| {r['config']} | `{r['flags']}` | {rms} | {mx} | {r['steps']} | {outcome} |")


def main() -> int:
    args = _parse_args()
    out = Path(args.out)
    rows = []
    picks = args.only if args.only else range(len(CONFIGS))
    for n, i in enumerate(picks, 1):
        name, flags = CONFIGS[i]
        print(f"[{n}/{len(picks)}] {name}", file=sys.stderr, flush=True)
        rows.append(_run_config(name, flags, out / f"config{i}", args.duration))
    _print_table(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "formulations.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
