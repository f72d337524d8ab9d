"""The paper's periodic force at every phase: does any start roll the robot over?

    python -m bench.phases [--phases 12] [--robots nominal,heavier] [--controllers dmpc,cmpc]
                           [--duration 40] [--jobs 2] [--out DIR]

The paper's force (5 N at 1 rad/s in surge, sway and heave; ``bench.partners.force_csv``)
started at each of ``--phases`` phases spread evenly over one period, on the nominal robot
and on the robot 20 % heavier than its model (``docs/examples/heavier20.toml``), with the
DMPC and the CMPC at their default settings, exact sensors, the estimator on, from rest on
the helix's feasible target. Every run is flown in process (``agents.loop.run_loop``):
iterations only, no wall clock, the same figures on any machine.

Per run: whether the robot rolled over (left the model's domain) and when, its error over
the whole run and from when it joined the path (``common.tracking``), its largest roll and
pitch, and the longest stretch of steps in which the roll or the pitch moment changed sign
at every step while over a tenth of its limit (a chattering iteration: the moments of a
robot that rolled over alternated so before it did). Per robot and controller: roll-overs,
the median joined RMS, and the DMPC/CMPC ratio of the medians. Writes ``DIR/phases.json``
and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench.record import stamp

ROBOTS = {"nominal": None, "heavier": "docs/examples/heavier20.toml"}
CONTROLLERS = ("dmpc", "cmpc")
#: a moment counts towards chatter when over this fraction of its limit
CHATTER_FRACTION = 0.1


def chatter(u: np.ndarray, limits) -> int:
    """The longest run of steps in which the roll or the pitch moment (columns 2 and 3 of
    the applied forces ``u``, K x 5) changed sign at every step, each over
    ``CHATTER_FRACTION`` of its limit."""
    longest = 0
    for j in (2, 3):
        m = u[:, j]
        big = np.abs(m) > CHATTER_FRACTION * limits[j]
        flip = (np.sign(m[1:]) != np.sign(m[:-1])) & big[1:] & big[:-1]
        run = 0
        for f in flip:
            run = run + 1 if f else 0
            longest = max(longest, run)
    return int(longest)


def measure(case: dict) -> dict:
    """One run of ``case`` (robot, controller, phase, duration): its figures."""
    from agents.loop import run_loop
    from bench.partners import force_csv, reference
    from common.control.settings import MPCSettings
    from common.model.params import RobotParams
    from common.model.plant_params import load_plant_params
    from common.tracking import error_windows
    from plant.core import PlantError

    root = Path(__file__).resolve().parents[1]
    ref = reference(case["duration"])
    path = ROBOTS[case["robot"]]
    plant = load_plant_params(str(root / path) if path else None)
    params = RobotParams()
    out = dict(case, rolled_over_s=None, reason=None)
    with tempfile.TemporaryDirectory() as tmp:
        csv = force_csv(Path(tmp) / "force.csv", case["phase"], case["duration"])
        try:
            r = run_loop(
                case["controller"], params, MPCSettings(), ref, plant, str(csv),
                estimator=True,
            )  # fmt: skip
            t, x, u = r.t, r.x, r.u
        except PlantError as exc:
            out["rolled_over_s"] = float(getattr(exc, "t_s", math.nan))
            out["reason"] = str(exc)
            t = getattr(exc, "t", np.zeros(0))
            x = getattr(exc, "x", np.zeros((0, 12)))
            u = np.zeros((0, 5))
    e = np.linalg.norm(x[:, :3] - ref.eta_ref[: len(x), :3], axis=1)
    w = error_windows(t, e)
    limits = np.asarray(params.tau_max, dtype=float)
    out.update(
        steps=len(e),
        whole=w["whole"],
        joined=w["joined"],
        joined_s=w["joined_s"],
        max_tilt_rad=float(np.abs(x[:, 3:5]).max()) if len(x) else None,
        chatter_steps=chatter(u, limits) if len(u) > 1 else 0,
    )
    return out


def _rms(window) -> float:
    """A run's RMS in a window (inf: no such window, rolled over or never joined)."""
    if not window or window.get("rms_m") is None:
        return math.inf
    return float(window["rms_m"])


def summary(rows: list[dict]) -> list[dict]:
    """Per robot and controller: runs, roll-overs, the median joined RMS (a run that
    rolled over or never joined counts as worse than any), the longest chatter."""
    out = []
    for robot in dict.fromkeys(r["robot"] for r in rows):
        for c in dict.fromkeys(r["controller"] for r in rows):
            mine = [r for r in rows if r["robot"] == robot and r["controller"] == c]
            if not mine:
                continue
            joined = sorted(
                math.inf if r["rolled_over_s"] is not None else _rms(r["joined"]) for r in mine
            )
            out.append({
                "robot": robot, "controller": c, "runs": len(mine),
                "rolled_over": sum(r["rolled_over_s"] is not None for r in mine),
                "median_joined_m": float(np.median(joined)) if joined else None,
                "worst_joined_m": joined[-1] if joined else None,
                "max_tilt_rad": max((r["max_tilt_rad"] or 0.0) for r in mine),
                "chatter_steps": max(r["chatter_steps"] for r in mine),
            })  # fmt: skip
    return out


def _cm(v) -> str:
    return (
        "rolled over or never joined" if v is None or not math.isfinite(v) else f"{100 * v:.3g} cm"
    )


def table(rows: list[dict]) -> str:
    """The summary per robot and controller, then the DMPC/CMPC ratio per robot."""
    s = summary(rows)
    lines = [
        "| robot | controller | runs | rolled over | joined RMS: median / worst | max roll or "
        "pitch | longest chatter |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in s:
        lines.append(
            f"| {r['robot']} | {r['controller']} | {r['runs']} | {r['rolled_over']} | "
            f"{_cm(r['median_joined_m'])} / {_cm(r['worst_joined_m'])} | "
            f"{r['max_tilt_rad']:.2f} rad | {r['chatter_steps']} steps |"
        )
    by = {(r["robot"], r["controller"]): r for r in s}
    ratios = []
    for robot in dict.fromkeys(r["robot"] for r in s):
        d, c = by.get((robot, "dmpc")), by.get((robot, "cmpc"))
        if d and c and c["median_joined_m"] and math.isfinite(c["median_joined_m"]):
            ratios.append(f"{robot} {d['median_joined_m'] / c['median_joined_m']:.2f}")
    if ratios:
        lines.append(f"\nDMPC/CMPC, the medians of the joined RMS: {', '.join(ratios)}.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.phases", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--phases", type=int, default=12, help="phases spread over one period")
    ap.add_argument("--robots", default="nominal,heavier", help="comma-separated: nominal, heavier")
    ap.add_argument("--controllers", default="dmpc,cmpc", help="comma-separated: dmpc, cmpc")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated s of each run")
    ap.add_argument("--jobs", type=int, default=2, help="runs flown at once")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-phases"), help="output dir")
    args = ap.parse_args(argv)
    robots, controllers = args.robots.split(","), args.controllers.split(",")
    if any(r not in ROBOTS for r in robots):
        ap.error(f"--robots: each of {', '.join(ROBOTS)}")
    if any(c not in CONTROLLERS for c in controllers):
        ap.error("--controllers: dmpc and/or cmpc")
    if not 1 <= args.phases <= 48 or args.jobs < 1:
        ap.error("--phases: 1..48; --jobs: at least 1")
    if not 12.0 <= args.duration <= 600.0:
        ap.error("--duration: 12..600 s")
    phases = [2 * math.pi * i / args.phases for i in range(args.phases)]
    cases = [
        {"robot": r, "controller": c, "phase": round(p, 6), "duration": args.duration}
        for r in robots for c in controllers for p in phases
    ]  # fmt: skip
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for i, row in enumerate(pool.map(measure, cases), 1):
            rows.append(row)
            how = (
                f"rolled over at {row['rolled_over_s']:.1f} s"
                if row["rolled_over_s"] is not None
                else f"joined {_cm(_rms(row['joined']))}"
            )
            print(f"[phases] {i}/{len(cases)} {row['robot']} {row['controller']} "
                  f"phase {row['phase']:.2f}: {how}", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    conditions = (
        f"the paper's force from each of {args.phases} phases; "
        f"{' and '.join(robots)} robot; exact sensors, estimator on; the helix from rest, "
        f"{args.duration:g} s; default settings; in process, iterations only"
    )
    figures = {
        "rows": rows,
        "summary": summary(rows),
        "runs": len(rows),
        "rolled_over": sum(r["rolled_over_s"] is not None for r in rows),
    }
    record = stamp("phases", argv, conditions, figures)
    (args.out / "phases.json").write_text(json.dumps(record, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
