"""Which steady turns can this robot fly at all? For a level or descending circle of
speed V and radius R, solve the trim (constant body velocities and attitude, nu_dot = 0,
no sway force) that needs the smallest fraction s of the generalised-force limits, banking
and side-slipping as it likes (|phi|, |theta| <= 1.2 rad). s <= 1: feasible.

    python -m bench.envelope [--out DIR]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import casadi as ca
import numpy as np

from bench.record import stamp
from common.model.dynamics import coriolis, damping, restoring, rotation_J1
from common.model.params import RobotParams


def min_force_fraction(
    p: RobotParams, V: float, R: float, Vz: float = 0.0, attitude_max: float = 1.2
):
    """(s, phi, theta, beta) of the trim needing the least fraction s of the limits."""
    x = ca.MX.sym("x", 4)  # phi, theta, beta (heading minus course), s
    phi, th, beta, s = x[0], x[1], x[2], x[3]
    psi_dot = V / R
    nu1 = rotation_J1(phi, th, beta).T @ ca.vertcat(V, 0, Vz)
    nu2 = ca.vertcat(
        -ca.sin(th) * psi_dot,
        ca.cos(th) * ca.sin(phi) * psi_dot,
        ca.cos(th) * ca.cos(phi) * psi_dot,
    )
    nu = ca.vertcat(nu1, nu2)
    tau = coriolis(p, nu) + damping(p, nu) + restoring(p, ca.vertcat(0, 0, 0, phi, th, beta))
    act = ca.vertcat(tau[0], tau[2], tau[3], tau[4], tau[5]) / np.asarray(p.tau_max)
    g = ca.vertcat(tau[1], act - s, -act - s)
    solver = ca.nlpsol(
        "trim",
        "ipopt",
        {"x": x, "f": s, "g": g},
        {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"},
    )
    best = None
    for b0 in np.linspace(-3.0, 3.0, 9):
        for p0 in (-0.5, 0.0, 0.5):
            r = solver(
                x0=[p0, 0, b0, 1],
                lbx=[-attitude_max, -attitude_max, -np.pi, 0],
                ubx=[attitude_max, attitude_max, np.pi, 10],
                lbg=np.r_[0, [-np.inf] * 10],
                ubg=np.r_[0, [0] * 10],
            )
            if solver.stats()["success"] and (best is None or float(r["f"]) < best[0]):
                best = (float(r["f"]), *np.asarray(r["x"]).ravel()[:3])
    return best


#: the turns tried: speed V (m/s), radius R (m), descent Vz (m/s)
TURNS = (
    (0.25, 0.5, 0.1),
    (0.2, 0.3, 0.0),
    (0.25, 0.3, 0.0),
    (0.3, 0.3, 0.0),
    (0.3, 0.4, 0.0),
    (0.3, 0.5, 0.0),
    (0.3, 0.5, 0.1),
    (0.3, 1.0, 0.0),
)


def table(rows: list[dict]) -> str:
    """The Markdown table of the turns tried (``main``'s rows)."""
    lines = [
        "| speed V (m/s) | radius R (m) | descent (m/s) | force fraction s "
        "| roll (rad) | pitch (rad) | side-slip (rad) | feasible |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['V']} | {r['R']} | {r['Vz']} | {r['s']:.2f} | {r['phi']:.2f} "
            f"| {r['theta']:.2f} | {r['beta']:.2f} | {'yes' if r['s'] <= 1 else 'no'} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.envelope", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--json", help="also write the table here")
    ap.add_argument("--out", type=Path, help="also write DIR/envelope.json (the rows, dated)")
    args = ap.parse_args(argv)
    p = RobotParams()
    rows = []
    for V, R, Vz in TURNS:
        s, phi, th, beta = min_force_fraction(p, V, R, Vz)
        rows.append({"V": V, "R": R, "Vz": Vz, "s": s, "phi": phi, "theta": th, "beta": beta})
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    if args.out:
        conditions = (
            "the steady-turn trim needing the smallest fraction of the force limits, "
            "roll and pitch within 1.2 rad, side-slip free; the model's nominal parameters"
        )
        args.out.mkdir(parents=True, exist_ok=True)
        record = stamp("envelope", argv, conditions, {"rows": rows})
        (args.out / "envelope.json").write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
