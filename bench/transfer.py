"""A path requested mid-run whose start is out of reach: the transfer, in closed loop.

    python -m bench.transfer [--distances 0.5,1,2] [--directions 4] [--controllers dmpc,cmpc]
                             [--at 20] [--jobs 2] [--out DIR]

The hard case: the robot 20 % heavier than its model, the paper's force, exact sensors,
the estimator on. The robot flies the helix; at ``--at`` s a straight path (10 s at
(0.05, 0.05, 0.02) m/s) is requested whose start is each of ``--distances`` from the
target, in each of ``--directions`` directions (ahead, left, down, and back-up-right; six
adds up and behind). The planner reaches it by a transfer and starts its clock at the
transfer's end (``common.reference.transfer``), as ``launch.py goto`` asks it; one more
case per controller joins the 1 m path at once, its clock running from the request (the
planner's way before the transfer, reach unbounded), to show what the transfer changes.
Each case is flown in process (``agents.loop.run_loop``) until 12 s after the path's
begin (``PATH_S`` and ``SETTLE_S``): iterations only, no wall clock, the same figures on
any machine.

Per case: whether the robot rolled over (left the model's domain), its largest roll and
pitch from the request on, its largest error against its reference in the transfer, and
its RMS error on the path from 2 s after its begin. Writes ``DIR/transfer.json`` and
prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench.record import stamp

HEAVIER = "docs/examples/heavier20.toml"
#: the directions of the requests' starts from the target (unit vectors, NED: z down)
DIRECTIONS = (
    ("ahead (+x)", (1.0, 0.0, 0.0)),
    ("left (-y)", (0.0, -1.0, 0.0)),
    ("down (+z)", (0.0, 0.0, 1.0)),
    ("back, up, right", (-1.0, 1.0, -1.0)),
    ("up (-z)", (0.0, 0.0, -1.0)),
    ("behind (-x)", (-1.0, 0.0, 0.0)),
)
#: the requested path: a straight line at this velocity, m/s, for PATH_S
VELOCITY = (0.05, 0.05, 0.02)
PATH_S = 10.0
#: the figures on the path are taken from this long after its begin, s
SETTLE_S = 2.0


def reference(at_s: float, offset, reach: float | None, horizon: int = 6):
    """The run's target with the request at ``at_s``: (RunReference, request step, begin
    step, transfer s). ``reach``: None, the planner's (a transfer when out of reach); inf,
    joined at once with the clock running from the request."""
    from common.model.params import DT, INITIAL_STATE, RobotParams
    from common.reference import transfer
    from common.reference.path import HelixPath, SampledPath
    from common.reference.run import RunReference, planned_target
    from common.reference.windows import Planner

    p = RobotParams()
    k_req = int(round(at_s / DT))
    probe = Planner(p, HelixPath(), DT, horizon)
    probe.first(INITIAL_STATE)
    while probe.last.end < k_req + 5:
        probe.ahead()
    here = probe.target_at(k_req)[:3]
    t = np.arange(0.0, 60.0 + 1e-9, 0.1)
    path = SampledPath(t, here + np.asarray(offset) + t[:, None] * np.asarray(VELOCITY), "far")
    reach = transfer.REACH_M if reach is None else reach
    _, begin = probe.new_path(k_req, path, reach=reach)
    steps = begin + int(round((PATH_S + SETTLE_S) / DT))
    n = steps + horizon
    x, u, eta, nu, _ = planned_target(
        p, HelixPath(), INITIAL_STATE, DT, n, horizon, "feasible", ((k_req, path, reach),)
    )
    ref = RunReference(np.arange(n + 1) * DT, eta, nu, x, u, steps, horizon, "feasible")
    return ref, k_req, begin, (begin - k_req) * DT


def measure(case: dict) -> dict:
    """One case: the figures of one closed-loop run."""
    from agents.loop import run_loop
    from common.control.settings import MPCSettings
    from common.model.params import DT, RobotParams
    from common.model.plant_params import load_plant_params
    from common.model.sensors import load_sensors
    from common.reference.path import PathError
    from plant.core import PlantError

    root = Path(__file__).resolve().parent.parent
    offset = case["distance_m"] * np.asarray(case["unit"]) / np.linalg.norm(case["unit"])
    reach = math.inf if case["at_once"] else None
    out = {k: case[k] for k in ("controller", "direction", "distance_m", "at_once")}
    try:
        ref, k_req, begin, transfer_s = reference(case["at_s"], offset, reach)
    except PathError as exc:  # the planner would reject the request: a row that says so
        return dict(out, rejected=str(exc), transfer_s=None, rolled_over_s=None,
                    max_roll_rad=None, max_pitch_rad=None, transfer_max_cm=None,
                    path_rms_cm=None)  # fmt: skip
    out["transfer_s"], out["rejected"] = transfer_s, None
    try:
        r = run_loop(
            case["controller"], RobotParams(), MPCSettings(), ref,
            load_plant_params(str(root / HEAVIER)), "paper", load_sensors("ideal", 0),
            estimator=True,
        )  # fmt: skip
        x, t = r.x, r.t
        out["rolled_over_s"] = None
    except PlantError as exc:
        x, t = np.asarray(exc.x), np.asarray(exc.t)
        out["rolled_over_s"] = float(exc.t_s)
    e = np.linalg.norm(x[:, :3] - ref.eta_ref[: len(x), :3], axis=1)
    after = t >= k_req * DT - 1e-9
    out["max_roll_rad"] = float(np.abs(x[after, 3]).max()) if after.any() else None
    out["max_pitch_rad"] = float(np.abs(x[after, 4]).max()) if after.any() else None
    moving = after & (t < begin * DT)
    out["transfer_max_cm"] = float(100 * e[moving].max()) if moving.any() else None
    on = t >= begin * DT + SETTLE_S - 1e-9
    out["path_rms_cm"] = (
        float(100 * np.sqrt(np.mean(e[on] ** 2))) if on.any() and not out["rolled_over_s"] else None
    )
    return out


def _cm(v) -> str:
    return "—" if v is None else f"{v:.2f} cm"


def table(rows: list[dict]) -> str:
    lines = [
        "| controller | start of the path | join | transfer | rolled over | max roll / pitch "
        "| transfer: largest error | on the path: RMS |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        join = "at once, clock running" if r["at_once"] else "transfer, clock from its end"
        if r.get("rejected"):
            lines.append(f"| {r['controller']} | {r['distance_m']:g} m {r['direction']} "
                         f"| {join} | rejected: {r['rejected']} | | | | |")  # fmt: skip
            continue
        rolled = "no" if r["rolled_over_s"] is None else f"**at {r['rolled_over_s']:.1f} s**"
        att = (
            "—" if r["max_roll_rad"] is None
            else f"{r['max_roll_rad']:.2f} / {r['max_pitch_rad']:.2f} rad"
        )  # fmt: skip
        lines.append(
            f"| {r['controller']} | {r['distance_m']:g} m {r['direction']} | {join} "
            f"| {r['transfer_s']:.1f} s | {rolled} | {att} | {_cm(r['transfer_max_cm'])} "
            f"| {_cm(r['path_rms_cm'])} |"
        )
    transfers = [r for r in rows if not r["at_once"]]
    rolled = sum(r["rolled_over_s"] is not None for r in transfers)
    refused = sum(bool(r.get("rejected")) for r in transfers)
    lines.append(f"\n{len(transfers)} transfers, {rolled} rolled over, {refused} rejected.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.transfer", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--distances", default="0.5,1,2", help="the starts' distances, m")
    ap.add_argument("--directions", type=int, default=4, help=f"1..{len(DIRECTIONS)}")
    ap.add_argument("--controllers", default="dmpc,cmpc", help="comma-separated")
    ap.add_argument("--at", type=float, default=20.0, help="the request's time, s (>= 5)")
    ap.add_argument("--jobs", type=int, default=2, help="cases flown at once")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-transfer"), help="output dir")
    args = ap.parse_args(argv)
    try:
        distances = [float(v) for v in args.distances.split(",")]
    except ValueError:
        ap.error(f"--distances: a comma-separated list of metres, got {args.distances!r}")
    if not distances or any(not 0 < d <= 5 for d in distances):
        ap.error("--distances: each in (0, 5] m")
    if not 1 <= args.directions <= len(DIRECTIONS):
        ap.error(f"--directions: 1..{len(DIRECTIONS)}")
    controllers = args.controllers.split(",")
    if any(c not in ("dmpc", "cmpc") for c in controllers):
        ap.error("--controllers: dmpc and/or cmpc")
    if not args.at >= 5 or args.jobs < 1:
        ap.error("--at: at least 5 s; --jobs: at least 1")
    cases = []
    for c in controllers:
        for name, unit in DIRECTIONS[: args.directions]:
            for d in distances:
                cases.append({"controller": c, "direction": name, "unit": unit,
                              "distance_m": d, "at_once": False, "at_s": args.at})  # fmt: skip
        cases.append({"controller": c, "direction": DIRECTIONS[0][0], "unit": DIRECTIONS[0][1],
                      "distance_m": 1.0, "at_once": True, "at_s": args.at})  # fmt: skip
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for i, row in enumerate(pool.map(measure, cases), 1):
            rows.append(row)
            rolled = row["rolled_over_s"]
            how = (
                "rejected"
                if row["rejected"]
                else ("rolled over" if rolled else _cm(row["path_rms_cm"]))
            )
            once = " at once" if row["at_once"] else ""
            print(f"[transfer] {i}/{len(cases)} {row['controller']} {row['distance_m']:g} m "
                  f"{row['direction']}{once}: {how}", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    conditions = (
        "robot 20 % heavier than its model, the paper's force, exact sensors, estimator on; "
        f"the helix, a straight path requested at t = {args.at:g} s; default settings; in "
        "process, iterations only"
    )
    transfers = [r for r in rows if not r["at_once"]]
    figures = {
        "rows": rows,
        "transfers": len(transfers),
        "rolled_over": sum(r["rolled_over_s"] is not None for r in transfers),
        "rejected": sum(bool(r["rejected"]) for r in transfers),
    }
    record = stamp("transfer", argv, conditions, figures)
    (args.out / "transfer.json").write_text(json.dumps(record, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
