"""Do the DMPC's rounds converge to the centralised optimum? J after K rounds against the
CMPC's J, at states of the hard case.

    python -m bench.convergence [--rounds 30] [--every 20] [--duration 40] [--out DIR]

The hard case: the robot 20 % heavier than its model, the paper's force, exact sensors,
the estimator on, the helix; the DMPC (combined rounds, ``agents.combine``) flies it in
process and every ``--every`` steps its inputs are kept: the estimated state, the target's
horizon, the estimated disturbance and the agents' newest plans. At each kept state the
benchmark then runs K = 1 .. ``--rounds`` rounds of each way of combining a round's plans
(``combine``: ``subspace``, the default; ``mixing``, each agent moving its own plan by
``mixing`` of its best response), every one from the same plans (the newest, shifted),
without an early stop, and the CMPC's problem from the same plans, solved to convergence
(200 Gauss-Newton iterations). It reports, per K, the median and the largest over the
states of J_DMPC(K) / J_CMPC - 1, whether that ever rose with K at a state, and the
rounds each state needed to come within 1 %.

J is the plant-wide cost of the plans (the CMPC's cost function). In process,
iterations only (no wall-clock limit): the same figures on any machine. Writes
``DIR/convergence.json`` and ``DIR/convergence.png`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.record import stamp
from common.control.settings import ATTITUDE_SMOOTH

#: the plant the states come from (relative to the checkout)
HEAVIER = "docs/examples/heavier20.toml"
#: the combinations measured, the default first
COMBINES = ("subspace", "mixing")
#: within this of the CMPC's J: the rounds "needed"
WITHIN = 0.01
#: the CMPC's iterations at each state: its optimum
CMPC_ITERATIONS = 200


def kept_states(
    duration: float, every: int, root: Path, smooth: float = ATTITUDE_SMOOTH
) -> tuple[list, object]:
    """Run the hard case with the DMPC (combined rounds) in process; (k, x, window,
    disturbance, newest plans) every ``every`` steps from step ``every`` on, and the
    settings."""
    from agents.loop import run_loop
    from common.control.settings import MPCSettings
    from common.model.params import DT, INITIAL_STATE, RobotParams
    from common.model.plant_params import load_plant_params
    from common.model.sensors import load_sensors
    from common.reference.path import load_path
    from common.reference.run import build_run_reference, default_cache_dir

    settings = MPCSettings(combine="subspace", attitude_smooth=smooth)
    ref = build_run_reference(
        RobotParams(), load_path("helix"), INITIAL_STATE, DT, duration, settings.horizon,
        "feasible", str(default_cache_dir()),
    )  # fmt: skip
    kept = []

    def observe(k, x, window, disturbance, latest):
        if k > 0 and k % every == 0 and latest:
            kept.append((k, x, window, disturbance, latest))

    run_loop(
        "dmpc", RobotParams(), settings, ref, load_plant_params(str(root / HEAVIER)), "paper",
        load_sensors("ideal", 0), estimator=True, observe=observe,
    )  # fmt: skip
    return kept, settings


def measure(state, settings, rounds: int, agents: dict, cmpc) -> dict:
    """At one kept state: J_CMPC and, per combination, J after each of ``rounds`` rounds."""
    from agents.combine import Combination
    from agents.core import SUBSYSTEMS, PeerPlan, RefWindow, shift_plan, wrap_heading_reference
    from agents.loop import combined_rounds, exchange_rounds

    k, x, window, disturbance, latest = state
    wrapped = RefWindow(wrap_heading_reference(window.x_ref, x[5]), window.u_ref)
    U0 = np.zeros((settings.horizon, len(SUBSYSTEMS)))
    for n, sub in SUBSYSTEMS.items():
        U0[:, sub.input_index] = shift_plan(latest[n].u, k - latest[n].seq)
    first = next(iter(agents["subspace"].values()))
    comb = Combination(first.b)
    p = first.b.pack(x, U0, wrapped, disturbance)
    Uc, res = cmpc.solve(x, wrapped, U0, disturbance)
    j_cmpc = comb.cost(Uc, p)
    out = {"k": k, "t_s": round(k * settings.dt, 6), "cmpc_status": res.status,
           "j_cmpc": j_cmpc, "j_start": comb.cost(U0, p)}  # fmt: skip
    for name in COMBINES:
        mine = {n: PeerPlan(v.seq, v.round, v.u.copy()) for n, v in latest.items()}
        for a in agents[name].values():
            a.own = PeerPlan(k - 1, 0, shift_plan(mine[a.name].u, 0))
        run = combined_rounds if name == "subspace" else exchange_rounds
        js = []
        for plans in run(agents[name], k, x, window, rounds, mine, disturbance, 0.0):
            U = np.zeros_like(U0)
            for n, sub in SUBSYSTEMS.items():
                U[:, sub.input_index] = plans[n].u
            js.append(comb.cost(U, p))
        out[name] = [j / j_cmpc - 1 for j in js]
    return out


def summary(states: list[dict], rounds: int) -> dict:
    """Per combination: per K the median and largest gap, whether a gap ever rose with K,
    and the rounds needed to come within ``WITHIN`` (None: not within ``rounds``)."""
    out = {}
    for name in COMBINES:
        gaps = np.array([s[name] + [s[name][-1]] * (rounds - len(s[name])) for s in states])
        need = []
        for g in gaps:
            within = np.flatnonzero(g <= WITHIN)
            need.append(int(within[0]) + 1 if within.size else None)
        rose = [bool(np.any(np.diff(g) > 1e-12 * max(1.0, abs(g).max()))) for g in gaps]
        out[name] = {
            "median_gap": np.median(gaps, axis=0).tolist(),
            "max_gap": gaps.max(axis=0).tolist(),
            "states_where_it_rose": int(sum(rose)),
            "rounds_to_1pct": need,
        }
    return out


def table(figures: dict, ks=(1, 2, 3, 5, 10, 20, 30)) -> str:
    rounds = figures["rounds"]
    ks = [k for k in ks if k <= rounds]
    head = " | ".join(f"K = {k}" for k in ks)
    lines = [
        f"J_DMPC(K) / J_CMPC - 1 after K rounds, median / largest over {figures['states']} states:",
        "",
        f"| combination | {head} | rose with K at | rounds to within 1 %: median / largest |",
        "|---|" + "---|" * len(ks) + "---|---|",
    ]
    for name in COMBINES:
        s = figures["by_combination"][name]
        cells = [f"{s['median_gap'][k - 1]:.1e} / {s['max_gap'][k - 1]:.1e}" for k in ks]
        need = s["rounds_to_1pct"]
        met = [n for n in need if n is not None]
        never = len(need) - len(met)
        text = (f"{int(np.median(met))} / {max(met)}" if met else "-") + (
            f" ({never} states not within {rounds})" if never else ""
        )
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {s['states_where_it_rose']} states | {text} |"
        )
    return "\n".join(lines)


def plot(figures: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    K = np.arange(1, figures["rounds"] + 1)
    for name, colour in zip(COMBINES, ("tab:blue", "tab:orange"), strict=True):
        s = figures["by_combination"][name]
        ax.semilogy(K, np.maximum(s["median_gap"], 1e-12), color=colour, label=f"{name}, median")
        ax.semilogy(K, np.maximum(s["max_gap"], 1e-12), color=colour, ls="--",
                    label=f"{name}, largest")  # fmt: skip
    ax.axhline(1e-3, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("rounds K")
    ax.set_ylabel("J_DMPC(K) / J_CMPC - 1")
    ax.set_title("rounds against the centralised optimum (heavier robot, the paper's force)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.convergence", description=__doc__.split("\n\n")[1]
    )
    ap.add_argument("--rounds", type=int, default=30, help="rounds at each state (1-50)")
    ap.add_argument("--every", type=int, default=20, help="keep a state every this many steps")
    ap.add_argument("--duration", type=float, default=40.0, help="the run's simulated time, s")
    ap.add_argument(
        "--attitude-smooth", type=float, default=ATTITUDE_SMOOTH,
        help="the attitude penalty's hinge rounded over this width, rad (0: the hinge; "
        f"default {ATTITUDE_SMOOTH:g}, the MPCs')",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("runs/bench-convergence"), help="output dir")
    args = ap.parse_args(argv)
    if not 1 <= args.rounds <= 50:
        ap.error(f"--rounds must be in 1..50, got {args.rounds}")
    if args.every < 1:
        ap.error(f"--every must be at least 1, got {args.every}")
    if not 0.0 <= args.attitude_smooth <= 0.1:
        ap.error(f"--attitude-smooth must be in 0..0.1 rad, got {args.attitude_smooth:g}")
    if not 1.0 <= args.duration <= 600.0:
        ap.error(f"--duration must be in 1..600 s, got {args.duration:g}")
    from agents.core import SUBSYSTEMS, CentralisedMPC, SubsystemAgent
    from common.model.params import RobotParams

    root = Path(__file__).resolve().parents[1]
    print(f"[convergence] the hard case, {args.duration:g} s, in process ...", flush=True)
    kept, settings = kept_states(args.duration, args.every, root, args.attitude_smooth)
    if not kept:
        ap.error("no state kept: --every is longer than the run")
    agents = {
        name: {n: SubsystemAgent(n, RobotParams(), replace(settings, combine=name))
               for n in SUBSYSTEMS}
        for name in COMBINES
    }  # fmt: skip
    cmpc = CentralisedMPC(RobotParams(), replace(settings, max_iter=CMPC_ITERATIONS))
    states = []
    for i, state in enumerate(kept, 1):
        states.append(measure(state, settings, args.rounds, agents, cmpc))
        s = states[-1]
        print(
            f"[convergence] {i}/{len(kept)} t = {s['t_s']:g} s: after {args.rounds} rounds "
            + ", ".join(f"{n} {s[n][-1]:.1e}" for n in COMBINES),
            file=sys.stderr, flush=True,
        )  # fmt: skip
    figures = {
        "rounds": args.rounds,
        "states": len(states),
        "within": WITHIN,
        "by_combination": summary(states, args.rounds),
        "at_states": states,
    }
    conditions = (
        "robot 20 % heavier than its model, the paper's force, exact sensors, estimator on, "
        f"helix; states every {args.every} steps of a {args.duration:g} s DMPC run; each "
        f"combination {args.rounds} rounds from the same plans, no early stop; the CMPC "
        f"solved to {CMPC_ITERATIONS} iterations; the attitude penalty "
        + (f"smoothed over {args.attitude_smooth:g} rad" if args.attitude_smooth else "a hinge")
        + "; in process, iterations only"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    record = stamp("convergence", argv, conditions, figures)
    (args.out / "convergence.json").write_text(json.dumps(record, indent=1) + "\n")
    plot(figures, args.out / "convergence.png")
    print(table(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
