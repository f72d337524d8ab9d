"""The simulated robot's true parameters, read from a TOML file (``--plant-params``).

The plant simulates the real robot, which is not the controllers' model: a file gives the
parameters it differs in, named as in ``common.model.params.RobotParams``; keys left out
keep the nominal value. The controllers keep the nominal model. For example, a robot 20 %
heavier than its model (``docs/examples/heavier20.toml``)::

    m = 3.899
    b = 3.894
    Ix = 0.0276
    added_mass = [40.13, 68.84, 70.56, 0.0732, 0.0768, 0.0492]
    linear_damping = [16.29, 14.35, 32.9, 0.1966, 0.2029, 0.1341]

    [thrusters]
    thrust_max = [45, 45, 52, 52, 52]
    time_constant = 0.1   # s, first-order thruster lag (0: ideal)

An unknown key, a list of the wrong length, or a non-physical value (not finite, a mass or
inertia not positive, a damping or time constant negative) is a one-line ValueError.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from common.model.params import RobotParams

#: scalar parameters a file may set, and whether they must be > 0 (else any finite value)
SCALARS = {"m": True, "b": True, "Ix": True, "Iy": True, "Iz": True, "z_B": False}
#: vector parameters (6 each), and whether they must be > 0 (else >= 0)
VECTORS = {"added_mass": False, "linear_damping": False, "quadratic_damping": False}
THRUSTER_KEYS = ("thrust_max", "time_constant")


@dataclass(frozen=True)
class PlantParams:
    """The true robot: its parameters and its thrusters' first-order time constant."""

    robot: RobotParams = dataclasses.field(default_factory=RobotParams)
    time_constant: float = 0.0  #: thruster lag, s (0: the thrust follows its command at once)


def load_plant_params(path: str | None) -> PlantParams:
    """The true robot of ``path`` (None: the nominal robot, ideal thrusters)."""
    if not path:
        return PlantParams()
    where = f"--plant-params {path}"
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where}: cannot read it ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: not valid TOML ({exc})") from None
    thrusters = data.pop("thrusters", {})
    if not isinstance(thrusters, dict):
        raise ValueError(f"{where}: [thrusters] must be a table")
    known = set(SCALARS) | set(VECTORS)
    for key in list(data) + [f"thrusters.{k}" for k in thrusters]:
        if key.split(".")[-1] not in (known if "." not in key else THRUSTER_KEYS):
            raise ValueError(f"{where}: unknown key {key!r}")
    changes = {k: _scalar(where, k, v, SCALARS[k]) for k, v in data.items() if k in SCALARS}
    changes |= {k: _vector(where, k, v, 6) for k, v in data.items() if k in VECTORS}
    nominal = RobotParams()
    geometry = nominal.geometry
    if "thrust_max" in thrusters:
        limits = _vector(where, "thrusters.thrust_max", thrusters["thrust_max"], 5, positive=True)
        geometry = dataclasses.replace(geometry, thrust_max=limits)
    tc = thrusters.get("time_constant", 0.0)
    tc = _scalar(where, "thrusters.time_constant", tc, positive=False, non_negative=True)
    robot = dataclasses.replace(nominal, geometry=geometry, **changes)
    return PlantParams(robot, tc)


def _number(where: str, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def _scalar(where, key, v, positive: bool, non_negative: bool = False) -> float:
    x = _number(where, key, v)
    if positive and x <= 0:
        raise ValueError(f"{where}: {key} must be positive, got {x:g}")
    if non_negative and x < 0:
        raise ValueError(f"{where}: {key} must not be negative, got {x:g}")
    return x


def _vector(where, key, v, n: int, positive: bool = False) -> tuple:
    if not isinstance(v, list) or len(v) != n:
        raise ValueError(f"{where}: {key} must be a list of {n} numbers")
    xs = tuple(_number(where, key, x) for x in v)
    if any(x < 0 or (positive and x == 0) for x in xs):
        which = "positive" if positive else "non-negative"
        raise ValueError(f"{where}: {key} must be {which} numbers, got {list(xs)}")
    return xs
