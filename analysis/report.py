"""The paper's figures and tables from recordings alone (``python launch.py report``).

Every number and curve comes from the MCAP files given (each run is a run directory or an
MCAP file, read with its later segments ``X-2.mcap``, ``X-3.mcap``, ... of a restarted
recorder; any segment may be unfinished, i.e. its recorder was killed, and is then read up to
its last flushed chunk): the run's settings from the
``dmpc.run`` metadata and the plant's ``started`` event, the trajectory from ``state``, the
controls from ``thrust``, the computation time from the plans' ``solve_ms`` and the step
latency from the stamps. Figures (PNG, matplotlib):

* Fig. 3 / Fig. 7: 3D trajectories against the reference (without / with disturbance);
* Fig. 4 / Fig. 8: x, y, z against time;
* Fig. 5: the horizon study (x against time for each N);
* Fig. 6: the controls against their limits;
* Table 2: computation time per update; and the tracking errors of every run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis.summary import summarise
from common.bus.keys import kind_of
from common.control import registry
from common.model.params import RobotParams
from common.recording.mcap_io import read_run
from common.tracking import JOIN_BOUND_M

#: the paper's Table 2 (MATLAB fmincon, i7-10700), s per update
PAPER_TABLE2 = {"cmpc": 0.3729, "dmpc": 0.0348}
#: the paper's Fig. 5 claim: with N = 1 and N = 3 the DMPC trajectories diverge
PAPER_DIVERGING_HORIZONS = (1, 3)
FAILED_RMS_M = 1.0  #: a run whose error exceeds this, or that stopped early, diverged
GOOD_RMS_M = 0.02  #: the tracking bar (RMS, m)


@dataclass
class Run:
    """One recording, reduced to what the figures need."""

    path: str
    controller: str
    disturbance: str
    horizon: int | None
    t: np.ndarray
    pos: np.ndarray  #: (n, 3) robot positions, NED
    ref: np.ndarray  #: (n, 3) the user's reference
    u: np.ndarray  #: (K, 5) applied [X, Z, K, M, N]
    tu: np.ndarray
    summary: dict
    label: str = ""
    per_update_ms: list = field(default_factory=list)
    segments: list = field(default_factory=list)  #: SegmentInfo of each MCAP file read, in order

    @property
    def diverged(self) -> bool:
        rms = self.summary.get("rms_position_error_m")
        return (not self.summary.get("completed")) or rms is None or rms > FAILED_RMS_M


def _run_controller(plans: list[dict]) -> str:
    """The run's controller from its plans: DMPC when any subsystem planned, else the one named."""
    controllers = sorted({p["controller"] for p in plans})
    return (
        registry.DISTRIBUTED
        if any(c in registry.SUBSYSTEM_NAMES for c in controllers)
        else (controllers[0] if controllers else "unknown")
    )


def _plant_started_data(msgs) -> dict:
    """The ``data`` of the plant's ``started`` event ({} without one): the run's settings."""
    started = [
        m.data
        for m in msgs
        if kind_of(m.topic) == "event"
        and m.data.get("kind") == "started"
        and m.data.get("source") == "plant"
    ]
    return (started[0].get("data") or {}) if started else {}


def _run_horizon(data: dict, msgs) -> int | None:
    """The horizon N from the started event, else from the first reference's length."""
    horizon = data.get("horizon")
    if horizon is None:
        refs = [m.data for m in msgs if kind_of(m.topic) == "reference"]
        horizon = len(refs[0]["u_ref"]) if refs else None
    return horizon


def _per_update_ms(plans: list[dict]) -> list[float]:
    """Computation time of each update after step 0 (the initialisation), in step order.

    A DMPC update is its five subsystems solving in parallel, so the slowest final-round
    solve of each step (summed over rounds); a CMPC/BSC update is its solve."""
    per_update = {}
    for p in plans:
        key = (p["seq"], p["round"])
        per_update[key] = max(per_update.get(key, 0.0), p["solve_ms"])
    by_seq = {}
    for (seq, _), v in per_update.items():
        by_seq[seq] = by_seq.get(seq, 0.0) + v
    return [by_seq[k] for k in sorted(by_seq) if k > 0]


def load_run(path: str) -> Run:
    """Reduce one run's recording to a Run: ``path`` is a run directory (its run.mcap,
    run-2.mcap, ...) or an MCAP file ``X.mcap`` (with the ``X-<n>.mcap`` beside it), each
    segment finished or not. Raises ValueError for a path that holds no recording of a run."""
    try:
        rec = read_run(path)
    except FileNotFoundError:
        raise ValueError(f"recording not found: {path}") from None
    meta = rec.metadata.get("dmpc.run", {})
    msgs = rec.messages(valid_only=True)
    # the robot's path from the ground truth (recordings from before it: the state)
    kind = "truth" if any(kind_of(m.topic) == "truth" for m in msgs) else "state"
    states = sorted((m.data for m in msgs if kind_of(m.topic) == kind), key=lambda s: s["seq"])
    thrusts = sorted((m.data for m in msgs if kind_of(m.topic) == "thrust"), key=lambda s: s["seq"])
    if not states:
        raise ValueError(f"{path}: no state messages: not a recording of a run")
    plans = [m.data for m in msgs if kind_of(m.topic) in ("plan", "round")]
    controller = _run_controller(plans)
    data = _plant_started_data(msgs)
    disturbance = str(data.get("disturbance", meta.get("disturbance", "none")))
    horizon = _run_horizon(data, msgs)
    per_update_ms = _per_update_ms(plans)
    summary = summarise(
        [(m.topic, m.log_time, m.publish_time, m.data) for m in msgs], controller, str(path)
    )
    return Run(
        path=str(path),
        controller=controller,
        disturbance=disturbance,
        horizon=horizon,
        t=np.array([s["t"] for s in states]),
        pos=np.array([s["eta"][:3] for s in states]),
        ref=np.array([s["eta_ref"][:3] for s in states]),
        u=np.array([th["u_cmd"] for th in thrusts]) if thrusts else np.zeros((0, 5)),
        tu=np.array([th["t"] for th in thrusts]),
        summary=summary,
        per_update_ms=per_update_ms,
        segments=list(rec.segments),
    )


# -- figures ------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLOURS = {"dmpc": "tab:red", "cmpc": "tab:blue", "bsc": "tab:green"}


def _label(run: Run) -> str:
    return run.label or f"{run.controller.upper()}" + (f" N={run.horizon}" if run.horizon else "")


def fig_3d(runs: list[Run], path: Path, title: str) -> None:
    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if runs:
        r0 = runs[0]
        ax.plot(r0.ref[:, 0], r0.ref[:, 1], -r0.ref[:, 2], "k--", lw=1.5, label="reference")
    for r in runs:
        ax.plot(
            r.pos[:, 0],
            r.pos[:, 1],
            -r.pos[:, 2],
            color=COLOURS.get(r.controller),
            lw=1.2,
            label=_label(r),
        )
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("height −z (m)")
    ax.set_title(title)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_axes(runs: list[Run], path: Path, title: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate(("x (m)", "y (m)", "z down (m)")):
        ax = axes[i]
        if runs:
            ax.plot(runs[0].t, runs[0].ref[:, i], "k--", lw=1.5, label="reference")
        for r in runs:
            ax.plot(r.t, r.pos[:, i], color=COLOURS.get(r.controller), lw=1.1, label=_label(r))
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_horizon(runs: list[Run], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    if runs:
        ax.plot(runs[0].t, runs[0].ref[:, 0], "k--", lw=1.5, label="reference")
    for r in sorted(runs, key=lambda r: r.horizon or 0):
        ax.plot(
            r.t,
            r.pos[:, 0],
            lw=1.1,
            label=f"N = {r.horizon}" + (" (diverged)" if r.diverged else ""),
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (m)")
    ax.set_title("Fig. 5: DMPC with different horizons (x axis)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_controls(run: Run, path: Path, params: RobotParams) -> None:
    plt = _plt()
    names = ("X (N)", "Z (N)", "K (N m)", "M (N m)", "N (N m)")
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), sharex=True)
    for i, ax in enumerate(axes):
        lim = params.tau_max[i]
        if len(run.u):
            ax.plot(run.tu, run.u[:, i], color=COLOURS.get(run.controller), lw=1.0)
        ax.axhline(lim, color="k", ls=":", lw=1)
        ax.axhline(-lim, color="k", ls=":", lw=1)
        ax.set_ylabel(names[i])
        ax.set_ylim(-1.15 * lim, 1.15 * lim)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"Fig. 6: controls of {_label(run)} against their limits (dotted)")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the report ---------------------------------------------------------------------------
def _recording_name(run: Run) -> str:
    """`<run dir>/run.mcap` (+ the later segments' names) for the report's table."""
    if not run.segments:
        return f"`{Path(run.path).parent.name}/{Path(run.path).name}`"
    first = Path(run.segments[0].path)
    later = [Path(seg.path).name for seg in run.segments[1:]]
    return f"`{first.parent.name}/{first.name}`" + (
        f" + {', '.join(f'`{n}`' for n in later)}" if later else ""
    )


def _recording_note(run: Run) -> str:
    """'' when every segment was finished, else which were recovered from a killed recorder."""
    killed = [Path(seg.path).name for seg in run.segments if not seg.finished]
    return (
        f"; recording unfinished (recorder killed, read up to its last flush): {', '.join(killed)}"
        if killed
        else ""
    )


def _cm(v) -> str:
    return "-" if v is None else f"{v * 100:.2f} cm"


def _is_paper_horizon(r: Run) -> bool:
    """Whether r belongs in the controller comparison: any non-DMPC run, or DMPC at N = 6."""
    return r.controller != "dmpc" or r.horizon in (None, 6)


def _pick(rs: list[Run]) -> list[Run]:
    """One run per controller (the first of each) for the comparison figures."""
    seen, res = set(), []
    for r in rs:
        if r.controller not in seen:
            seen.add(r.controller)
            res.append(r)
    return res


def _write_figures(
    runs: list[Run], base: list[Run], dist: list[Run], horizons: list[Run], out: Path
) -> list[str]:
    """Draw Fig. 3 to 8 (those the runs allow) into out; returns their file names, in order."""
    params = RobotParams()
    figures = []
    if base:
        fig_3d(_pick(base), out / "fig3_trajectories.png", "Fig. 3: trajectories, no disturbance")
        fig_axes(
            _pick(base), out / "fig4_axes.png", "Fig. 4: each axis against time, no disturbance"
        )
        figures += ["fig3_trajectories.png", "fig4_axes.png"]
    if len({r.horizon for r in horizons}) > 1:
        fig_horizon(horizons, out / "fig5_horizons.png")
        figures.append("fig5_horizons.png")
    ctrl_run = next((r for r in _pick(base) if r.controller == "dmpc"), (base or runs)[0])
    fig_controls(ctrl_run, out / "fig6_controls.png", params)
    figures.append("fig6_controls.png")
    if dist:
        fig_3d(
            _pick(dist),
            out / "fig7_trajectories_disturbance.png",
            "Fig. 7: trajectories with the paper's disturbance",
        )
        fig_axes(
            _pick(dist),
            out / "fig8_axes_disturbance.png",
            "Fig. 8: each axis against time, with disturbance",
        )
        figures += ["fig7_trajectories_disturbance.png", "fig8_axes_disturbance.png"]
    return figures


def _tracking_lines(runs: list[Run]) -> list[str]:
    """The report's opening and its table of every run's tracking errors."""
    lines = [
        "# Report",
        "",
        f"Built from {len(runs)} recording(s) alone; every number below is recomputed from them.",
        "",
    ]
    bound = _cm(JOIN_BOUND_M)
    lines += [
        "## Tracking errors (position error against the reference path: over the whole run, "
        f"and from when the robot joined the path, within {bound} from then on)",
        "",
    ]
    lines += [
        "| recording | controller | N | disturbance | RMS, whole run | max, whole run "
        "| joined at | RMS, joined | max, joined | steps | outcome |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        s = r.summary
        outcome = ("diverged / stopped" if r.diverged else "completed") + _recording_note(r)
        joined = "never" if s.get("joined_s") is None else f"{s['joined_s']:.1f} s"
        lines.append(
            f"| {_recording_name(r)} | {r.controller} | {r.horizon} | {r.disturbance} "
            f"| {_cm(s['rms_position_error_m'])} | {_cm(s['max_position_error_m'])} "
            f"| {joined} | {_cm(s.get('joined_rms_position_error_m'))} "
            f"| {_cm(s.get('joined_max_position_error_m'))} | {s['steps']} | {outcome} |"
        )
    return lines


def _table2_lines(base: list[Run]) -> tuple[list[str], dict]:
    """Table 2 (computation time per update against the paper's) and its mean ms by controller."""
    lines = ["", "## Table 2: computation time per update", ""]
    lines += [
        "| controller | this project, mean (ms) | p50 (ms) "
        "| paper (ms, MATLAB fmincon, i7-10700) |",
        "|---|---|---|---|",
    ]
    t2 = {}
    for c in ("cmpc", "dmpc"):
        rs = [r for r in base if r.controller == c and r.per_update_ms]
        if rs:
            v = np.asarray(rs[0].per_update_ms)
            t2[c] = float(v.mean())
            lines.append(
                f"| {c.upper()} | {v.mean():.3f} | {np.median(v):.3f} "
                f"| {PAPER_TABLE2[c] * 1e3:.1f} |"
            )
    lines += [
        "",
        "A DMPC update is the five subsystems solving in parallel: per step, the slowest "
        "subsystem's solve of each exchange round, summed over the rounds (the initial step, "
        "Algorithm 1's centralised solve, is excluded).",
    ]
    if "cmpc" in t2 and "dmpc" in t2:
        ratio = t2["dmpc"] / t2["cmpc"]
        paper = PAPER_TABLE2["dmpc"] / PAPER_TABLE2["cmpc"]
        lines += [
            "",
            f"Ratio DMPC / CMPC: **{ratio:.3f}** here against **{paper:.3f}** in the paper.",
        ]
        if ratio > 1.5 * paper:
            lines.append(
                "This does not reproduce the paper: with a structure-exploiting solver the "
                "centralised problem (30 inputs) is cheap, and the cooperative DMPC solves "
                "three rounds per step."
            )
    return lines, t2


def _horizon_differences(horizons: list[Run]) -> list[str]:
    """How the DMPC runs at the paper's diverging horizons compare with its Fig. 5."""
    diffs = []
    for n in PAPER_DIVERGING_HORIZONS:
        rs = [r for r in horizons if r.horizon == n]
        if not rs:
            continue
        s = rs[0].summary
        rms, joined = s["rms_position_error_m"], s.get("joined_rms_position_error_m")
        if rs[0].diverged:
            diffs.append(f"- As in the paper (its Fig. 5), DMPC with N = {n} diverges or stops.")
        elif joined is not None and joined <= GOOD_RMS_M:
            diffs.append(
                f"- The paper says DMPC with N = {n} diverges (its Fig. 5); here it joins the "
                f"path at {s['joined_s']:.1f} s and tracks it, RMS {_cm(joined)} from then on "
                f"({_cm(rms)} over the whole run): the controllers track a dynamically "
                "feasible target, so a short horizon suffices."
            )
        else:
            diffs.append(
                f"- The paper says DMPC with N = {n} diverges (its Fig. 5); here it stays "
                f"bounded but tracks poorly, RMS {_cm(rms)} over the whole run."
            )
    return diffs


def _controller_differences(base: list[Run], dist: list[Run]) -> list[str]:
    """How BSC against the MPCs, and the MPCs under disturbance, compare with the paper."""
    diffs = []

    def tracked(r) -> bool:  # a run with no recorded state has no RMS
        return r.summary.get("rms_position_error_m") is not None

    bsc = [r for r in base if r.controller == "bsc" and tracked(r)]
    mpc = [r for r in base if r.controller in ("dmpc", "cmpc") and tracked(r)]
    if bsc and mpc:
        worse = all(
            bsc[0].summary["rms_position_error_m"] > r.summary["rms_position_error_m"] for r in mpc
        )
        diffs.append(
            f"- BSC is {'worse than' if worse else 'not worse than'} both MPCs without "
            f"disturbance ({_cm(bsc[0].summary['rms_position_error_m'])} RMS over the whole "
            "run), "
            f"{'as' if worse else 'unlike'} in the paper."
        )
    for r in dist:
        if r.controller in ("dmpc", "cmpc") and tracked(r):
            diffs.append(
                f"- With the paper's disturbance {r.controller.upper()} stays at "
                f"{_cm(r.summary['rms_position_error_m'])} RMS over the whole run "
                "(sensors ideal, the disturbance estimator on)."
            )
    return diffs


def _report_json(runs: list[Run], t2: dict, figures: list[str]) -> dict:
    """report.json: each run's figures, Table 2's means and the figures' file names."""
    return {
        "runs": [
            {
                "path": r.path,
                "controller": r.controller,
                "horizon": r.horizon,
                "disturbance": r.disturbance,
                "rms_position_error_m": r.summary["rms_position_error_m"],
                "max_position_error_m": r.summary["max_position_error_m"],
                "joined_s": r.summary.get("joined_s"),
                "joined_rms_position_error_m": r.summary.get("joined_rms_position_error_m"),
                "joined_max_position_error_m": r.summary.get("joined_max_position_error_m"),
                "per_update_ms_mean": float(np.mean(r.per_update_ms)) if r.per_update_ms else None,
                "diverged": r.diverged,
                "segments": [seg.as_dict() for seg in r.segments],
            }
            for r in runs
        ],
        "table2_ms": t2,
        "figures": figures,
    }


def write_report(paths: list[str], out: str | Path) -> Path:
    """Figures and report.md in ``out`` from the recordings ``paths``; returns report.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(p) for p in paths]
    base = [r for r in runs if r.disturbance == "none" and _is_paper_horizon(r)]
    dist = [r for r in runs if r.disturbance == "paper" and _is_paper_horizon(r)]
    horizons = [r for r in runs if r.controller == "dmpc" and r.disturbance == "none"]
    figures = _write_figures(runs, base, dist, horizons, out)
    lines = _tracking_lines(runs)
    table2, t2 = _table2_lines(base)
    lines += table2
    lines += ["", "## Where this project differs from the paper", ""]
    diffs = _horizon_differences(horizons) + _controller_differences(base, dist)
    lines += diffs or ["- (no comparison runs given)"]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(_report_json(runs, t2, figures), indent=2) + "\n")
    return report
