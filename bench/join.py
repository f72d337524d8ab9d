"""How fast the robot can join the path from rest: the planner's target, ramped in faster.

    python -m bench.join [--ramps 5,2,1,0.5,0.25] [--out DIR]

The robot starts at rest where the helix starts, but the helix moves off at 0.27 m/s at
once: no robot at rest can be on it. The planner's target leaves from the robot and the
weight of the path in its cost ramps in over ``FeasibleSettings.ramp_s`` (5 s by
default). This benchmark plans the target's first two windows (20 s) from rest with the
ramp shortened step by step and reports, for each, when the target joined the path (the
first time after which it stays within ``JOIN_BOUND_M``), how far it was off at worst,
and the largest fraction of the force limits it uses in its first 5 s (the target may
use ``margin`` = 0.85 of them). Where a shorter ramp no longer joins sooner, or the force
is at its margin, the join is as fast as the thrusters allow.

In process, iterations only (no wall-clock limit): the same figures on any machine.
Writes ``DIR/join.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.record import stamp
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.reference.feasible import FeasibleSettings
from common.reference.path import HelixPath
from common.reference.windows import Planner
from common.tracking import JOIN_BOUND_M, join_time

#: the horizon the published windows reach past their kept part (the controllers' N)
REACH = 6


def measure(ramp_s: float, windows: int = 2) -> dict:
    """The target's join from rest with the path's weight ramped in over ``ramp_s``."""
    params = RobotParams()
    settings = replace(FeasibleSettings(), ramp_s=ramp_s)
    planner = Planner(params, HelixPath(), DT, REACH, settings=settings, wall_s=None)
    ws = [planner.first(np.asarray(INITIAL_STATE, dtype=float))]
    for _ in range(windows - 1):
        ws.append(planner.ahead())
    x = np.vstack([w.x[:-1] for w in ws])
    ref = np.vstack([w.eta_ref[:-1] for w in ws])
    u = np.vstack([w.u for w in ws])
    t = np.arange(len(x)) * DT
    dev = np.linalg.norm(x[:, :3] - ref[:, :3], axis=1)
    fraction = np.abs(u) / np.asarray(params.tau_max)
    first = t < 5.0
    return {
        "ramp_s": ramp_s,
        "statuses": [w.status for w in ws],
        "joined_s": join_time(t, dev, JOIN_BOUND_M),
        "max_deviation_m": float(dev.max()),
        "force_fraction_max": float(fraction[first].max()),
        "force_fraction_by_input": fraction[first].max(axis=0).tolist(),
        "margin": settings.margin,
    }


def table(rows: list[dict]) -> str:
    lines = [
        f"| ramp (s) | target joined the path (within {100 * JOIN_BOUND_M:g} cm) | worst "
        "deviation | largest force fraction, first 5 s [X, Z, K, M, N] | windows |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        joined = "never" if r["joined_s"] is None else f"{r['joined_s']:.1f} s"
        by = ", ".join(f"{v:.2f}" for v in r["force_fraction_by_input"])
        lines.append(
            f"| {r['ramp_s']:g} | {joined} | {100 * r['max_deviation_m']:.1f} cm "
            f"| {r['force_fraction_max']:.2f} [{by}] | {', '.join(r['statuses'])} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.join", description=__doc__.split("\n\n")[1])
    ap.add_argument("--ramps", default="5,2,1,0.5,0.25", help="ramp times to try, s")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-join"), help="output directory")
    args = ap.parse_args(argv)
    try:
        ramps = [float(v) for v in args.ramps.split(",")]
    except ValueError:
        ap.error(f"--ramps: a comma-separated list of seconds, got {args.ramps!r}")
    if not ramps or any(not r > 0 for r in ramps):
        ap.error("--ramps: every ramp must be positive")
    rows = []
    for i, r in enumerate(ramps, 1):
        rows.append(measure(r))
        j = rows[-1]["joined_s"]
        joined = "never" if j is None else f"at {j:.1f} s"
        print(f"[join] {i}/{len(ramps)} ramp {r:g} s: joined {joined}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    conditions = (
        "the planner's target from rest at the helix's start, its first two windows (20 s), "
        "in process, iterations only (the same on any machine)"
    )
    figures = {"rows": rows, "join_bound_m": JOIN_BOUND_M}
    record = stamp("join", argv, conditions, figures)
    (args.out / "join.json").write_text(json.dumps(record, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
