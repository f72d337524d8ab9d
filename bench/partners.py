"""Partners against one-input agents under the paper's periodic force, at several phases.

    python -m bench.partners [--phases 0,1.5,3,4.5] [--duration 30] [--out DIR]

The paper's force (5 N at 1 rad/s in surge, sway and heave, the sway part a cosine: a
third of the force in sway, which no thruster pushes) is started at each phase given, on
the nominal robot, exact sensors, the estimator on, in process (``agents.loop.run_loop``,
DMPC, lockstep: iterations only, no wall clock, so the same figures on any machine).
For each phase it flies two runs: agents that optimise their own input with a partner's
(yaw with surge, roll with heave: ``--neighbours 1``, the default) and agents that
optimise their own input alone against their peers' fixed plans (``neighbours = 0``),
and reports each run's RMS position error against the path over t >= 10 s, and the
median over the phases. A run that leaves the model's domain (the force banks the robot
to the 71.6 degree bound) is a roll-over and counts as an infinite RMS.

Measured (2026-12-21, 30 s, phases 0, 1.5, 3.0, 4.5): median RMS 0.99 cm with partners
against 3.3 cm without, the partnered runs at most 1.01 cm. At phase 3.0 the outcome
turns on the machine's rounding: the partners rolled over on one of the project's 2-core
machines and not on another (docs/robustness.md). The test suite flies one phase
(tests/test_estimator.py); this is the study across phases it came from.
Writes ``DIR/partners.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from common.model.params import DT, INITIAL_STATE, RobotParams

#: the phases of the published study (rad)
PHASES = (0.0, 1.5, 3.0, 4.5)


def force_csv(path: Path, phase: float, duration: float) -> Path:
    """The paper's periodic force from ``phase`` as a disturbance CSV (t, X..N), 5 s past
    the run's end."""
    t = np.arange(0, duration + 5.0, 0.05)
    f = 5 * np.sin(t + phase)
    rows = np.column_stack([t, f, 5 * np.cos(t + phase), f, 0 * t, 0 * t, 0 * t])
    np.savetxt(path, rows, delimiter=",", header="t,X,Y,Z,K,M,N", comments="")
    return path


def reference(duration: float):
    """The run's feasible target on the helix (cached in the default cache directory)."""
    from common.reference.path import load_path
    from common.reference.run import build_run_reference, default_cache_dir

    return build_run_reference(
        RobotParams(), load_path("helix"), INITIAL_STATE, DT, duration, 6, "feasible",
        str(default_cache_dir()),
    )  # fmt: skip


def measure(phase: float, tmp: Path, ref, duration: float, **settings) -> dict:
    """{neighbours: RMS over t >= 10 s, m (inf: rolled over)} at one phase, with the
    MPC ``settings`` given (the rest the defaults)."""
    from agents.loop import run_loop
    from common.control.settings import MPCSettings
    from plant.core import PlantError

    csv = force_csv(tmp / f"paper_{phase:g}.csv", phase, duration)
    out = {}
    for neighbours in (0, 1):
        s = MPCSettings(neighbours=neighbours, **settings)
        try:
            r = run_loop("dmpc", RobotParams(), s, ref, disturbance=str(csv), estimator=True)
        except PlantError:  # rolled over
            out[neighbours] = math.inf
            continue
        e = np.linalg.norm(r.x[:, :3] - ref.eta_ref[: len(r.x), :3], axis=1)
        out[neighbours] = float(np.sqrt(np.mean(e[r.t >= 10] ** 2)))
    return out


def _cm(v: float) -> str:
    return "rolled over" if not math.isfinite(v) else f"{100 * v:.3f} cm"


def table(rows: list[dict]) -> str:
    lines = [
        "| phase (rad) | partners (neighbours 1): RMS, t >= 10 s | one input alone "
        "(neighbours 0) | ratio |",
        "|---|---|---|---|",
    ]
    for r in rows:
        ratio = r["partners_m"] / r["alone_m"] if math.isfinite(r["alone_m"]) else 0.0
        lines.append(
            f"| {r['phase']:g} | {_cm(r['partners_m'])} | {_cm(r['alone_m'])} | {ratio:.2f} |"
        )
    med1 = float(np.median([r["partners_m"] for r in rows]))
    med0 = float(np.median([r["alone_m"] for r in rows]))
    lines.append(f"| median | {_cm(med1)} | {_cm(med0)} | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.partners", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--phases", default=",".join(f"{p:g}" for p in PHASES), help="rad")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s of each run")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-partners"), help="output dir")
    args = ap.parse_args(argv)
    try:
        phases = [float(v) for v in args.phases.split(",")]
    except ValueError:
        ap.error(f"--phases: a comma-separated list of numbers, got {args.phases!r}")
    if not args.duration > 10:
        ap.error("--duration: more than 10 s (the error is taken over t >= 10 s)")
    args.out.mkdir(parents=True, exist_ok=True)
    ref = reference(args.duration)
    rows = []
    for i, phase in enumerate(phases, 1):
        m = measure(phase, args.out, ref, args.duration)
        rows.append({"phase": phase, "partners_m": m[1], "alone_m": m[0]})
        print(
            f"[partners] {i}/{len(phases)} phase {phase:g}: partners {_cm(m[1])}, "
            f"alone {_cm(m[0])}",
            flush=True,
        )
    data = {"duration_s": args.duration, "rows": rows}
    text = json.dumps(data, indent=1).replace("Infinity", '"rolled over"')
    (args.out / "partners.json").write_text(text + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
