"""The robustness study: DMPC, CMPC and BSC on robots that are not their model.

``python launch.py study --robustness`` runs every controller over a grid of conditions,
``--seeds`` runs a cell: a random per-parameter model error of 0, 10, 20 or 30 %, ideal or
default sensors, no disturbance or the paper's. Each seed draws the simulated robot's
parameters (each of mass, inertias, added masses, dampings and the centre of buoyancy's
height times its own factor, uniform in [1 - level, 1 + level]; buoyancy with the mass's
factor: the robot is trimmed, and an independent 30 % error of either would be a 9 N net
buoyancy, about the heave thrusters' whole force), its thrusters' lag (a first-order time
constant uniform in 0 .. 0.2 level s: 0-60 ms at 30 %) and the sensors' noise. The
controllers and the estimator keep the nominal model. The runs are in process
(``agents.loop.run_loop``: the cores, the estimator and the plant the processes run,
without the bus), two at a time, so that the study takes minutes
and not hours. A run that leaves the model's domain (|roll| or |pitch| > 1.45 rad: it
rolls over) fails; it stays in the results, and counts as worse than any run that tracked.

Each run's figures (``common.tracking.error_windows``) are over every step it flew: the
RMS and max of |p - p_ref| over the whole run, and from when it joined the path (the first
time after which the error stays within ``JOIN_BOUND_M`` to the end). Each cell's
percentiles (median, 90th) are over all its runs: a failed run ranks above every tracked
one ("rolled over" where a percentile falls on it); in the joined figure a run that never
joined ranks above every one that did ("never joined"), and below a failed one.

The study writes, in its ``--out`` directory:

- ``robustness.json``: ``format`` (2), ``meta`` (seeds, duration_s, wall_s, jobs, date,
  commit, join_bound_m, grid: the controllers, mismatch levels, sensors and disturbances),
  ``cells`` (``aggregate``: per cell runs, failed, never_joined, and ``whole`` and
  ``joined`` each ``p50_m`` and ``p90_m``, metres or a label) and ``runs``: every run, its
  cell and seed, ``lag_s`` and ``z_B_m`` (the thrusters' lag and the centre of buoyancy
  drawn; not in a study run before they were drawn), ``failed``, ``failed_at_s`` (the
  time of the step that left the domain) and ``reason`` (the plant's message; both None
  when it tracked), ``steps`` flown,
  ``whole`` and ``joined`` (each ``rms_m``, ``max_m``, ``mean_m``; over the steps flown,
  None when empty), ``joined_s`` (None: never joined) and ``wall_s``;
- ``robustness.md``: ``table_markdown`` of that JSON; ``robustness.png``: the figure.

With ``--out docs/results/robustness`` (``RESULTS``) it also rewrites the table in
docs/robustness.md, which is ``table_markdown`` of the committed JSON (a test checks it);
``python -m analysis.robustness`` rewrites that table from the committed JSON alone.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

from analysis.results import checkout_commit
from common.tracking import JOIN_BOUND_M, error_windows

CONTROLLERS = ("dmpc", "cmpc", "bsc")
MISMATCH = (0.0, 0.1, 0.2, 0.3)
SENSORS = ("ideal", "default")
DISTURBANCES = ("none", "paper")
#: the parameters drawn per seed (buoyancy follows the mass; the centre of buoyancy's
#: height and the thrusters' lag are drawn too: ``mismatched``)
SCALARS = ("m", "Ix", "Iy", "Iz")
#: the thrusters' largest lag per unit of model error, s: 0-60 ms at 30 %
LAG_PER_LEVEL_S = 0.2
VECTORS = ("added_mass", "linear_damping", "quadratic_damping")

ROOT = Path(__file__).resolve().parents[1]
#: the committed results (``--out docs/results/robustness``), the source of the doc's table
RESULTS = ROOT / "docs" / "results" / "robustness"
#: the page whose table is generated from ``RESULTS / "robustness.json"``
DOC = ROOT / "docs" / "robustness.md"
BEGIN, END = "<!-- robustness-table:begin -->", "<!-- robustness-table:end -->"
#: the version of robustness.json's layout (the module's docstring)
FORMAT = 2
#: what a percentile is when it falls on a failed run, or (joined) on one that never joined
FAILED, NEVER_JOINED = "rolled over", "never joined"
_RANK = {NEVER_JOINED: 1, FAILED: 2}  # above every figure (rank 0)
#: the doc's table while no results of this format are committed
PENDING = (
    "**Awaiting the study's run.** No results of this format (every run counted, whole-run\n"
    "and joined figures) are committed yet: `python launch.py study --robustness --out\n"
    "docs/results/robustness` (480 runs; the last full run took 16.5 min on the project's\n"
    "2-core machine) writes `docs/results/robustness/robustness.json` and this table from it.\n"
)


def mismatched(level: float, rng: np.random.Generator):
    """A robot whose parameters each differ from the model's by a factor uniform in
    [1 - level, 1 + level], the centre of buoyancy's height too, and whose thrusters lag
    their commands by a first-order time constant uniform in [0, ``LAG_PER_LEVEL_S`` *
    level] (0-60 ms at 30 %; ``common.model.plant_params.PlantParams``)."""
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
    change["z_B"] = p.z_B * (1 + rng.uniform(-level, level))
    lag = float(rng.uniform(0.0, LAG_PER_LEVEL_S * level))
    return PlantParams(dataclasses.replace(p, **change), lag)


def grid() -> dict:
    """The study's conditions (as robustness.json's ``meta.grid``)."""
    return {
        "controllers": list(CONTROLLERS),
        "mismatch": list(MISMATCH),
        "sensors": list(SENSORS),
        "disturbances": list(DISTURBANCES),
    }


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
    """One run: its cell, whether it failed (when, why), and its error figures over every
    step it flew (the module's docstring: robustness.json's ``runs``)."""
    from agents.loop import run_loop
    from common.control.settings import MPCSettings
    from common.model.params import RobotParams
    from common.model.sensors import load_sensors
    from plant.core import PlantError

    ref = _reference(duration)
    rng = np.random.default_rng([cell["seed"], int(round(cell["mismatch"] * 100))])
    plant = mismatched(cell["mismatch"], rng)
    sensors = load_sensors(cell["sensors"], cell["seed"])
    t0 = time.perf_counter()
    out = dict(cell, failed=False, failed_at_s=None, reason=None)
    out.update(lag_s=plant.time_constant, z_B_m=plant.robot.z_B)
    try:
        r = run_loop(
            cell["controller"], RobotParams(), MPCSettings(), ref, plant,
            cell["disturbance"], sensors, estimator=True,
        )  # fmt: skip
        t, x = r.t, r.x
    except PlantError as exc:
        t_s = getattr(exc, "t_s", None)
        out.update(failed=True, failed_at_s=None if t_s is None else round(t_s, 6))
        out["reason"] = str(exc)
        t, x = getattr(exc, "t", np.zeros(0)), getattr(exc, "x", np.zeros((0, 12)))
    e = np.linalg.norm(x[:, :3] - ref.eta_ref[: len(x), :3], axis=1)
    w = error_windows(t, e)
    out.update(steps=len(e), whole=w["whole"], joined=w["joined"], joined_s=w["joined_s"])
    out["wall_s"] = round(time.perf_counter() - t0, 3)
    return out


def _work(args):
    return run_cell(*args)


def _order(g: dict):
    """The sort key of a run or cell in ``g``'s order (robustness.json's ``meta.grid``)."""

    def key(r: dict) -> tuple:
        return (
            g["controllers"].index(r["controller"]),
            g["sensors"].index(r["sensors"]),
            g["disturbances"].index(r["disturbance"]),
            g["mismatch"].index(r["mismatch"]),
            r.get("seed", 0),
        )

    return key


def run_study(out: Path, seeds: int, duration: float, jobs: int) -> dict:
    """Run every cell (``jobs`` at a time), write the JSON, the table and the figure (and,
    when ``out`` is ``RESULTS``, the doc's table); the JSON's content."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = cells(seeds)
    _reference(duration)  # built (or loaded from its cache) once, before the workers
    runs, t0, shown = [], time.monotonic(), -1
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(jobs) as pool:
        for res in pool.imap_unordered(_work, [(c, duration) for c in todo]):
            runs.append(res)
            pct = 100 * len(runs) // len(todo)
            if pct // 10 != shown // 10 or len(runs) == len(todo):
                shown = pct
                el = time.monotonic() - t0
                print(
                    f"[robustness] {len(runs)}/{len(todo)} runs ({pct} %), {el:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
    g = grid()
    runs.sort(key=_order(g))
    meta = {
        "seeds": seeds,
        "duration_s": duration,
        "wall_s": round(time.monotonic() - t0, 1),
        "jobs": jobs,
        "date": date,
        "commit": checkout_commit(),
        "join_bound_m": JOIN_BOUND_M,
        "grid": g,
    }
    data = {"format": FORMAT, "meta": meta, "cells": aggregate(runs, g), "runs": runs}
    (out / "robustness.json").write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    (out / "robustness.md").write_text(markdown(data))
    figure(data, out / "robustness.png")
    if out.resolve() == RESULTS.resolve():
        sync_doc()
        print(f"robustness: the table in {DOC.relative_to(ROOT)} rewritten", flush=True)
    return data


# -- the cells: every run counted ------------------------------------------------------------


def percentile(outcomes: list, q: float):
    """The ``q``-th percentile (numpy's linear interpolation) of ``outcomes``, each a figure
    or a label (``NEVER_JOINED``, ``FAILED``) that ranks above every figure: where the
    percentile's interpolation takes a labelled outcome, it is that label."""
    if not outcomes:
        raise ValueError("no outcomes")
    v = sorted(outcomes, key=lambda o: (_RANK[o], 0.0) if isinstance(o, str) else (0, o))
    pos = q / 100 * (len(v) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if lo == hi:
        return v[lo]
    if isinstance(v[hi], str):  # the upper neighbour is the worse (v[lo] too, if labelled)
        return v[hi]
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


def outcomes(run: dict) -> tuple:
    """(whole, joined): the run's RMS error over the whole run and after it joined (m),
    or ``FAILED`` if it failed, or (joined) ``NEVER_JOINED`` if it never joined."""
    if run["failed"]:
        return FAILED, FAILED
    joined = NEVER_JOINED if run["joined_s"] is None else run["joined"]["rms_m"]
    return run["whole"]["rms_m"], joined


def aggregate(runs: list[dict], g: dict | None = None) -> list[dict]:
    """Per cell (controller, sensors, disturbance, mismatch; in ``g``'s order, default the
    study's grid): its runs, failed runs, tracked runs that never joined, and the median
    and 90th percentile of the whole-run and the joined RMS error over ALL its runs."""
    g = g or grid()
    groups: dict[tuple, list] = {}
    for r in runs:
        key = (r["controller"], r["sensors"], r["disturbance"], r["mismatch"])
        groups.setdefault(key, []).append(r)
    fields = ("controller", "sensors", "disturbance", "mismatch")
    rows = []
    for key, rs in groups.items():
        whole, joined = zip(*(outcomes(r) for r in rs), strict=True)
        rows.append(
            dict(
                zip(fields, key, strict=True),
                runs=len(rs),
                failed=sum(r["failed"] for r in rs),
                never_joined=sum(not r["failed"] and r["joined_s"] is None for r in rs),
                whole={"p50_m": percentile(whole, 50), "p90_m": percentile(whole, 90)},
                joined={"p50_m": percentile(joined, 50), "p90_m": percentile(joined, 90)},
            )
        )
    return sorted(rows, key=_order(g))


def _fig(v) -> str:
    return v if isinstance(v, str) else f"{100 * v:.2f}"


def _cell(c: dict) -> str:
    w, j = c["whole"], c["joined"]
    text = (
        f"whole {_fig(w['p50_m'])} / {_fig(w['p90_m'])}; "
        f"joined {_fig(j['p50_m'])} / {_fig(j['p90_m'])}; "
        f"{c['failed']} of {c['runs']} rolled over"
    )
    return text + (f", {c['never_joined']} never joined" if c["never_joined"] else "")


def _header(first: tuple, g: dict) -> list[str]:
    """A table's header: the ``first`` columns, then one per model error of the grid."""
    cols = list(first) + [f"±{100 * x:.0f} %" for x in g["mismatch"]]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def table_markdown(data: dict) -> str:
    """The doc's table, from robustness.json's content alone: a row per controller, sensors
    and disturbance, a column per model error; each cell the whole-run and the joined RMS
    error's median / 90th percentile (cm) over all its runs, and its failed runs."""
    if data.get("format") != FORMAT:
        raise ValueError(f"robustness.json of format {data.get('format')!r}, not {FORMAT}")
    m = data["meta"]
    g = m["grid"]
    by: dict[tuple, dict] = {}
    for c in aggregate(data["runs"], g):
        by[(c["controller"], c["sensors"], c["disturbance"], c["mismatch"])] = c
    bound = f"{100 * m['join_bound_m']:g} cm"
    lines = [
        f"Each cell, cm, over all its runs: **whole** = the RMS of |p - p_ref| over every "
        f"step, median / 90th percentile; **joined** = the same from when the robot joined "
        f"the path (its error within {bound} from then to the end), median / 90th "
        f"percentile; then its failed runs. A run that rolled over ranks above every run "
        f'that tracked ("{FAILED}" where a percentile falls on one); in the joined figure '
        f'one that never joined ranks above every one that did ("{NEVER_JOINED}").',
        "",
        *_header(("controller", "sensors", "disturbance"), g),
    ]
    for c in g["controllers"]:
        for s in g["sensors"]:
            for d in g["disturbances"]:
                keys = [(c, s, d, x) for x in g["mismatch"]]
                if not any(k in by for k in keys):
                    continue
                row = " | ".join(_cell(by[k]) if k in by else "-" for k in keys)
                lines.append(f"| {c} | {s} | {d} | {row} |")
    lines += ratio_lines(by, g)
    lines += [
        "",
        f"{len(data['runs'])} runs, {m['seeds']} seeds a cell; helix, {m['duration_s']:g} s, "
        f"lockstep in process, the estimator on; {m['date']}, commit `{m['commit']}`, "
        f"{m['wall_s'] / 60:.1f} min at {m['jobs']} at a time "
        f"(`python launch.py study --robustness --seeds {m['seeds']}`).",
    ]
    return "\n".join(lines) + "\n"


def ratio(a, b) -> float | str:
    """a / b of two percentiles (m or labels): a label where a is one (it ranks above every
    figure), 0 where only b is."""
    if isinstance(a, str):
        return a
    return 0.0 if isinstance(b, str) else a / b


def ratio_lines(by: dict, g: dict) -> list[str]:
    """The DMPC's joined median over the CMPC's, per sensors, disturbance and model error
    (none when no cell has runs of both)."""
    both = [k for k in by if k[0] == "dmpc" and ("cmpc", *k[1:]) in by]
    if not both:
        return []
    lines = [
        "",
        "DMPC / CMPC, the joined medians' ratio (a label where the DMPC's median is one):",
        "",
        *_header(("sensors", "disturbance"), g),
    ]
    for s in g["sensors"]:
        for d in g["disturbances"]:
            cells = []
            for x in g["mismatch"]:
                a, b = by.get(("dmpc", s, d, x)), by.get(("cmpc", s, d, x))
                if a is None or b is None:
                    cells.append("-")
                    continue
                r = ratio(a["joined"]["p50_m"], b["joined"]["p50_m"])
                cells.append(r if isinstance(r, str) else f"{r:.2f}")
            lines.append(f"| {s} | {d} | " + " | ".join(cells) + " |")
    return lines


def markdown(data: dict) -> str:
    """robustness.md: a title and ``table_markdown``."""
    return "# Robustness: every run counted\n\n" + table_markdown(data)


# -- the doc's table -------------------------------------------------------------------------


def doc_table(results: Path = RESULTS / "robustness.json") -> str:
    """What the doc's table must be: ``table_markdown`` of the committed results, or
    ``PENDING`` while there are none."""
    if not results.exists():
        return PENDING
    return table_markdown(json.loads(results.read_text()))


def doc_block(text: str) -> str:
    """The text between the table's markers in ``text``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise ValueError(f"the page has not one {BEGIN} ... {END} block")
    return text.split(BEGIN + "\n", 1)[1].split(END, 1)[0]


def sync_doc(doc: Path = DOC, results: Path = RESULTS / "robustness.json") -> bool:
    """Rewrite ``doc``'s table from ``results`` (``doc_table``); True if it changed."""
    text = doc.read_text()
    old = doc_block(text)
    new = doc_table(results)
    if new == old:
        return False
    doc.write_text(text.replace(f"{BEGIN}\n{old}{END}", f"{BEGIN}\n{new}{END}", 1))
    return True


# -- the figure ------------------------------------------------------------------------------


def figure(data: dict, path: Path) -> None:
    """Whole-run median (solid) and 90th percentile (dashed) and joined median (dotted)
    against the mismatch, one panel per sensors and disturbance, one colour per controller;
    a percentile that is a label is not drawn, and each cell's failed runs are a triangle
    at the top with their count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = data["meta"]["grid"]
    table = data["cells"]

    def cm(v):
        return math.nan if isinstance(v, str) else 100 * v

    ns, nd = len(g["sensors"]), len(g["disturbances"])
    fig, axes = plt.subplots(ns, nd, figsize=(5 * nd, 3.5 * ns), sharex=True, squeeze=False)
    for i, s in enumerate(g["sensors"]):
        for j, d in enumerate(g["disturbances"]):
            ax = axes[i][j]
            for n, c in enumerate(g["controllers"]):
                colour = f"C{n}"
                rows = [
                    r
                    for r in table
                    if (r["controller"], r["sensors"], r["disturbance"]) == (c, s, d)
                ]
                rows.sort(key=lambda r: r["mismatch"])
                x = [100 * r["mismatch"] for r in rows]
                ax.plot(x, [cm(r["whole"]["p50_m"]) for r in rows], "-o", color=colour,
                        label=f"{c.upper()} whole, median")  # fmt: skip
                ax.plot(x, [cm(r["whole"]["p90_m"]) for r in rows], "--", color=colour,
                        label=f"{c.upper()} whole, 90th pct")  # fmt: skip
                ax.plot(x, [cm(r["joined"]["p50_m"]) for r in rows], ":s", color=colour,
                        markersize=3, label=f"{c.upper()} joined, median")  # fmt: skip
                top = ax.get_xaxis_transform()  # x in data, y in the panel's height
                for r, xi in zip(rows, x, strict=True):
                    if r["failed"]:  # a triangle at the top, its count beside
                        y = 0.95 - 0.07 * n
                        ax.plot([xi], [y], "v", color=colour, transform=top)
                        ax.text(xi, y, f"{r['failed']}× ", color=colour, transform=top,
                                fontsize=7, ha="right", va="center")  # fmt: skip
            ax.set_yscale("log")
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, hi * 4)  # room at the top for the failures' triangles
            ax.set_title(f"sensors {s}, disturbance {d}")
            ax.grid(True, which="both", alpha=0.3)
            if i == ns - 1:
                ax.set_xlabel("model error, ± %")
            if j == 0:
                ax.set_ylabel("RMS error, cm")
    axes[0][0].legend(fontsize=6)
    fig.suptitle("every run counted; ▼ n×: the cell's runs that rolled over (a percentile "
                 "that falls on one is not drawn)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # the doc's table from the committed results, nothing rerun
    changed = sync_doc()
    print(f"{DOC.relative_to(ROOT)}: {'rewritten' if changed else 'up to date'}")
