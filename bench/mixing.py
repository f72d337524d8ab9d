"""Plan mixing against the horizon: which alpha keeps the agents' exchange stable.

    python -m bench.mixing [--horizons 6,10,20,30] [--duration 3] [--out DIR]

With the mixed rounds (``--combine mixing``, three of them), each agent's new plan is
alpha times its solution plus (1 - alpha) times its previous plan
(``MPCSettings.mixing``; the default is ``min(0.5, 3 / N)``). For each horizon N this
flies the in-process DMPC loop (``agents.loop.run_dmpc``, interpreted CasADi,
``jit=False``: no compilation; lockstep, iterations only, so the same figures on any
machine) from rest on the helix's feasible target for ``--duration`` simulated seconds,
three ways:

- the default mixing, agents that optimise with a partner (the default neighbourhood);
- alpha = 0.5, agents that optimise their own input alone (``neighbours = 0``): the
  Jacobi iteration of five such agents loses stability on long horizons;
- alpha = 0.5, agents with a partner.

It reports how far each run ends from the target (the position at the end against the
target's) and the largest roll or pitch it flew (the MPC's soft attitude bound keeps it
in the model's domain, 1.45 rad at most).

Measured (2026-12-21, N = 20, 3 s): default 0.068 cm off the target, alpha = 0.5 alone
more than 5 cm off, alpha = 0.5 with partners 0.0081 cm. The test suite keeps one case
(tests/test_core.py); this is the sweep over N. Writes ``DIR/mixing.json`` and prints a
Markdown table.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from common.model.params import DT, INITIAL_STATE, RobotParams

#: (label, settings changes) of the three ways each horizon is flown
CASES = (
    ("default mixing, partners", {}),
    ("alpha 0.5, one input alone", {"mixing": 0.5, "neighbours": 0}),
    ("alpha 0.5, partners", {"mixing": 0.5}),
)


def measure(horizon: int, duration: float, cache: Path, cases=CASES) -> dict:
    """{label: {"off_target_m", "max_tilt_rad", "mixing"}} for one horizon."""
    from agents.loop import run_dmpc
    from common.control.settings import MPCSettings
    from common.reference.path import HelixPath
    from common.reference.run import build_run_reference

    params = RobotParams()
    ref = build_run_reference(
        params, HelixPath(), INITIAL_STATE, DT, duration, horizon, "feasible", cache
    )
    base = MPCSettings(horizon=horizon, jit=False, combine="mixing", rounds=3, attitude_smooth=0.0)
    out = {}
    for label, change in cases:
        s = base.with_(**change) if change else base
        r = run_dmpc(params, s, ref)
        out[label] = {
            "mixing": s.mixing,
            "finite": bool(np.all(np.isfinite(r.u))),
            "off_target_m": float(np.linalg.norm(r.x[-1, :3] - ref.x_target[ref.steps, :3])),
            "max_tilt_rad": float(np.abs(r.x[:, 3:5]).max()),
        }
    return out


def table(rows: dict) -> str:
    labels = [label for label, _ in CASES]
    lines = [
        "| N | " + " | ".join(f"{x}: off the target at the end (max tilt)" for x in labels) + " |",
        "|---" * (len(labels) + 1) + "|",
    ]
    for n, cases in rows.items():
        cells = [
            f"{100 * c['off_target_m']:.4g} cm ({c['max_tilt_rad']:.2f} rad)"
            + ("" if c["finite"] else ", not finite")
            for c in (cases[label] for label in labels)
        ]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.mixing", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--horizons", default="6,10,20,30", help="N to try, comma-separated")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated s of each run")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-mixing"), help="output dir")
    args = ap.parse_args(argv)
    try:
        horizons = [int(v) for v in args.horizons.split(",")]
    except ValueError:
        ap.error(f"--horizons: a comma-separated list of integers, got {args.horizons!r}")
    if not horizons or any(n < 1 for n in horizons):
        ap.error("--horizons: every N must be at least 1")
    if not args.duration > 0:
        ap.error("--duration: must be positive")
    rows = {}
    with tempfile.TemporaryDirectory() as cache:
        for i, n in enumerate(horizons, 1):
            rows[n] = measure(n, args.duration, Path(cache))
            print(f"[mixing] {i}/{len(horizons)} N = {n} done", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    data = {"duration_s": args.duration, "rows": rows}
    (args.out / "mixing.json").write_text(json.dumps(data, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
