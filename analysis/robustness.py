"""The robustness study: DMPC, CMPC and BSC on robots that are not their model.

``python launch.py study --robustness`` runs every controller over a grid of conditions,
``--seeds`` runs a cell: a random per-parameter model error of 0, 10, 20 or 30 %, ideal or
default sensors, no disturbance or the paper's. Each seed draws the simulated robot's
parameters (each of mass, inertias, added masses and dampings times its own factor, uniform
in [1 - level, 1 + level]; buoyancy with the mass's factor: the robot is trimmed, and an
independent 30 % error of either would be a 9 N net buoyancy, about the heave thrusters'
whole force) and the sensors' noise. The controllers and the estimator keep the nominal
model. The runs are in process (``agents.loop.run_loop``: the cores, the estimator and the
plant the processes run, without the bus), two at a time, so that the study takes minutes
and not hours. A run that leaves the model's domain (rolls over) is a failure.

It writes ``robustness.json`` (every run), ``robustness.md`` (per cell the median and the
90th percentile of the RMS error over t >= 10 s against the path, and the failures) and
``robustness.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

CONTROLLERS = ("dmpc", "cmpc", "bsc")
MISMATCH = (0.0, 0.1, 0.2, 0.3)
SENSORS = ("ideal", "default")
DISTURBANCES = ("none", "paper")
#: the parameters drawn per seed (buoyancy follows the mass)
SCALARS = ("m", "Ix", "Iy", "Iz")
VECTORS = ("added_mass", "linear_damping", "quadratic_damping")


def mismatched(level: float, rng: np.random.Generator):
    """A robot whose parameters each differ from the model's by a factor uniform in
    [1 - level, 1 + level] (``common.model.plant_params.PlantParams``)."""
    from common.model.params import RobotParams
    from common.model.plant_params import PlantParams

    p = RobotParams()
    change = {}
    for name in SCALARS:
        change[name] = getattr(p, name) * (1 + rng.uniform(-level, level))
    change["b"] = p.b * change["m"] / p.m
    for name in VECTORS:
        v = np.asarray(getattr(p, name), dtype=float)
        change[name] = tuple(v * (1 + rng.uniform(-level, level, v.size)))
    return PlantParams(dataclasses.replace(p, **change), 0.0)


def cells(seeds: int) -> list[dict]:
    """Every run of the study, in an order that spreads the slow ones."""
    return [
        {"controller": c, "mismatch": m, "sensors": s, "disturbance": d, "seed": k}
        for k in range(seeds)
        for m in MISMATCH
        for s in SENSORS
        for d in DISTURBANCES
        for c in CONTROLLERS
    ]


_REF = {}


def _reference(duration: float):
    if duration not in _REF:
        from common.control.settings import MPCSettings
        from common.model.params import DT, INITIAL_STATE, RobotParams
        from common.reference.path import load_path
        from common.reference.run import build_run_reference, default_cache_dir

        N = MPCSettings().horizon
        _REF[duration] = build_run_reference(
            RobotParams(), load_path("helix"), INITIAL_STATE, DT, duration, N, "feasible",
            str(default_cache_dir()),
        )  # fmt: skip
    return _REF[duration]


def run_cell(cell: dict, duration: float) -> dict:
    """One run: its cell, its RMS and max error over t >= 10 s (m; None if it failed)."""
    from agents.loop import run_loop
    from analysis.summary import SETTLE_TIME_S
    from common.control.settings import MPCSettings
    from common.model.params import RobotParams
    from common.model.sensors import load_sensors
    from plant.core import PlantError

    ref = _reference(duration)
    rng = np.random.default_rng([cell["seed"], int(round(cell["mismatch"] * 100))])
    plant = mismatched(cell["mismatch"], rng)
    sensors = load_sensors(cell["sensors"], cell["seed"])
    t0 = time.perf_counter()
    out = dict(cell, rms_m=None, max_m=None, failed=None)
    try:
        r = run_loop(
            cell["controller"], RobotParams(), MPCSettings(), ref, plant,
            cell["disturbance"], sensors, estimator=True,
        )  # fmt: skip
        e = np.linalg.norm(r.x[:, :3] - ref.eta_ref[: len(r.x), :3], axis=1)[r.t >= SETTLE_TIME_S]
        if np.all(np.isfinite(e)):
            out.update(rms_m=float(np.sqrt(np.mean(e**2))), max_m=float(e.max()))
        else:
            out["failed"] = "non-finite state"
    except PlantError as exc:
        out["failed"] = str(exc)
    out["wall_s"] = time.perf_counter() - t0
    return out


def _work(args):
    return run_cell(*args)


def run_study(out: Path, seeds: int, duration: float, jobs: int) -> dict:
    """Run every cell (``jobs`` at a time), write the JSON, the table and the figure."""
    out.mkdir(parents=True, exist_ok=True)
    todo = cells(seeds)
    _reference(duration)  # built (or loaded from its cache) once, before the workers
    results, t0, shown = [], time.monotonic(), -1
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(jobs) as pool:
        for res in pool.imap_unordered(_work, [(c, duration) for c in todo]):
            results.append(res)
            pct = 100 * len(results) // len(todo)
            if pct // 10 != shown // 10 or len(results) == len(todo):
                shown = pct
                el = time.monotonic() - t0
                print(
                    f"[robustness] {len(results)}/{len(todo)} runs ({pct} %), {el:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
    results.sort(key=lambda r: tuple(str(r[k]) for k in ("controller", "mismatch", "seed")))
    table = aggregate(results)
    meta = {"seeds": seeds, "duration_s": duration, "wall_s": time.monotonic() - t0}
    (out / "robustness.json").write_text(json.dumps({**meta, "runs": results}, indent=1))
    (out / "robustness.md").write_text(markdown(table, meta))
    figure(table, out / "robustness.png")
    return {**meta, "table": table}


def aggregate(results: list[dict]) -> list[dict]:
    """Per cell (controller, sensors, disturbance, mismatch): runs, failures, and the
    median and 90th percentile of the RMS error of the runs that did not fail."""
    groups: dict[tuple, list] = {}
    for r in results:
        key = (r["controller"], r["sensors"], r["disturbance"], r["mismatch"])
        groups.setdefault(key, []).append(r)
    rows = []
    for key in sorted(groups, key=lambda k: (CONTROLLERS.index(k[0]), k[1], k[2], k[3])):
        rs = groups[key]
        ok = [r["rms_m"] for r in rs if r["rms_m"] is not None]
        rows.append(
            dict(
                zip(("controller", "sensors", "disturbance", "mismatch"), key, strict=True),
                runs=len(rs),
                failures=len(rs) - len(ok),
                p50_m=float(np.percentile(ok, 50)) if ok else None,
                p90_m=float(np.percentile(ok, 90)) if ok else None,
            )
        )
    return rows


def _cell(row: dict) -> str:
    if row["p50_m"] is None:
        return f"all {row['runs']} failed"
    text = f"{100 * row['p50_m']:.2f} / {100 * row['p90_m']:.2f}"
    return text + (f" ({row['failures']} failed)" if row["failures"] else "")


def markdown(table: list[dict], meta: dict) -> str:
    """The table: a row per controller, sensors and disturbance, a column per mismatch."""
    head = "| controller | sensors | disturbance | " + " | ".join(
        f"±{100 * m:.0f} %" for m in MISMATCH
    )
    lines = [
        "# Robustness: median / 90th percentile of the RMS error, cm",
        "",
        f"{meta['seeds']} seeds a cell; helix, {meta['duration_s']:g} s, lockstep in process, "
        "the estimator on; RMS of the true position's error over t ≥ 10 s against the path; "
        "a failed run rolled over (it leaves the model's domain).",
        "",
        head + " |",
        "|---|---|---|" + "---|" * len(MISMATCH),
    ]
    rows: dict[tuple, dict] = {}
    for r in table:
        rows.setdefault((r["controller"], r["sensors"], r["disturbance"]), {})[r["mismatch"]] = r
    for (c, s, d), by in rows.items():
        cells_ = " | ".join(_cell(by[m]) if m in by else "-" for m in MISMATCH)
        lines.append(f"| {c} | {s} | {d} | {cells_} |")
    lines += ["", f"Made by `python launch.py study --robustness --seeds {meta['seeds']}` "
              f"in {meta['wall_s'] / 60:.1f} min."]  # fmt: skip
    return "\n".join(lines) + "\n"


def figure(table: list[dict], path: Path) -> None:
    """Median (solid) and 90th percentile (dashed) against the mismatch, one panel per
    sensors and disturbance, one colour per controller; failures marked with their count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for i, s in enumerate(SENSORS):
        for j, d in enumerate(DISTURBANCES):
            ax = axes[i][j]
            for n, c in enumerate(CONTROLLERS):
                colour = f"C{n}"
                rows = [
                    r
                    for r in table
                    if (r["controller"], r["sensors"], r["disturbance"]) == (c, s, d)
                ]
                rows.sort(key=lambda r: r["mismatch"])
                x = [100 * r["mismatch"] for r in rows]
                p50 = [math.nan if r["p50_m"] is None else 100 * r["p50_m"] for r in rows]
                p90 = [math.nan if r["p90_m"] is None else 100 * r["p90_m"] for r in rows]
                ax.plot(x, p50, "-o", color=colour, label=f"{c.upper()} median")
                ax.plot(x, p90, "--", color=colour, label=f"{c.upper()} 90th pct")
                for r, xi, yi in zip(rows, x, p90, strict=True):
                    if r["failures"]:
                        ax.annotate(
                            f"{r['failures']}×", (xi, yi if yi == yi else 1.0), color=colour
                        )
            ax.set_yscale("log")
            ax.set_title(f"sensors {s}, disturbance {d}")
            ax.grid(True, which="both", alpha=0.3)
            if i == 1:
                ax.set_xlabel("model error, ± %")
            if j == 0:
                ax.set_ylabel("RMS error t ≥ 10 s, cm")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
