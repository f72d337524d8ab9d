"""The robot's sensors: which states each measures, how often, with what noise and bias.

``--sensors ideal`` measures nothing (the controllers read the truth), ``default`` is the
suite below, and a TOML file sets each sensor's rate, noise and bias or leaves it out:

```toml
[position]        # acoustic or vision positioning, x and y in NED, m
rate_hz = 5
sigma = 0.01      # one for all its components, or one each: [0.01, 0.02]
bias = [0.0, 0.0]
[depth]           # pressure, z, m (a table left out: the robot has no such sensor)
sigma = 0.002
```

Every sensor samples the true state at the plant's step times whose period it has come
round to (a rate is at most the step rate, 1/DT) and adds its bias and white Gaussian
noise; the heading is given wrapped to (-pi, pi], as a compass gives it. Sampled from one
``numpy.random.Generator`` seeded by ``--seed``: a run's noise is reproducible.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.model.params import DT


@dataclass(frozen=True)
class Sensor:
    """One sensor: the states it measures (indices into the 12-state x), its rate, noise
    standard deviation and constant bias (one per measured state)."""

    name: str
    indices: tuple
    rate_hz: float
    sigma: tuple
    bias: tuple

    @property
    def every(self) -> int:
        """It samples every ``every`` steps."""
        return max(1, int(round(1.0 / (self.rate_hz * DT))))

    def due(self, k: int) -> bool:
        return k % self.every == 0


#: the sensors there are: name -> (indices into x, what it is, unit)
KINDS = {
    "position": ((0, 1), "x, y in NED (acoustic or vision positioning)", "m"),
    "depth": ((2,), "z, depth (pressure)", "m"),
    "attitude": ((3, 4, 5), "phi, theta, psi (AHRS; psi wrapped)", "rad"),
    "rates": ((9, 10, 11), "body angular rates p, q, r (gyroscope)", "rad/s"),
    "velocity": ((6, 7, 8), "body velocity u, v, w (Doppler velocity log)", "m/s"),
}
#: the ``default`` suite: 10 Hz, no bias, these standard deviations
DEFAULT_SIGMA = {
    "position": 0.005,
    "depth": 0.002,
    "attitude": 0.01,
    "rates": 0.01,
    "velocity": 0.01,
}
DEFAULT_RATE_HZ = 10.0
HEADING = 5  #: index of the heading in x (its measurement is wrapped)


def default_suite() -> tuple[Sensor, ...]:
    return tuple(_sensor(n, {"rate_hz": DEFAULT_RATE_HZ, "sigma": DEFAULT_SIGMA[n]}) for n in KINDS)


def ideal_suite() -> tuple[Sensor, ...]:
    """Every sensor at the step rate with no noise: what an estimator is fed when the
    sensors are ideal."""
    return tuple(_sensor(n, {"rate_hz": DEFAULT_RATE_HZ, "sigma": 0.0}) for n in KINDS)


class Sensors:
    """A suite of sensors and its random generator."""

    def __init__(self, suite: tuple[Sensor, ...], seed: int = 0, name: str = "default"):
        self.suite = suite
        self.name = name
        self.rng = np.random.default_rng(seed)

    @property
    def measured(self) -> tuple[int, ...]:
        """The states some sensor measures (sorted)."""
        return tuple(sorted({i for s in self.suite for i in s.indices}))

    def sample(self, k: int, x) -> dict[str, list[float]]:
        """The sensors due at step k, each its reading of the true state ``x``."""
        x = np.asarray(x, dtype=float)
        out = {}
        for s in self.suite:
            if not s.due(k):
                continue
            noise = self.rng.standard_normal(len(s.indices)) * np.asarray(s.sigma)
            y = x[list(s.indices)] + np.asarray(s.bias) + noise
            if HEADING in s.indices:
                j = s.indices.index(HEADING)
                y[j] = wrap_angle(y[j])
            out[s.name] = y.tolist()
        return out


def wrap_angle(a: float) -> float:
    """``a`` in (-pi, pi]."""
    w = math.remainder(a, 2 * math.pi)
    return math.pi if w == -math.pi else w


def load_sensors(spec: str, seed: int = 0) -> Sensors | None:
    """The suite for ``--sensors``: None for ``ideal``; ValueError with a one-line reason
    for anything else that is not ``default`` or a valid TOML file."""
    if spec == "ideal":
        return None
    if spec == "default":
        return Sensors(default_suite(), seed, "default")
    path = Path(spec)
    if path.suffix.lower() != ".toml":
        raise ValueError(f"--sensors: expected ideal, default or a .toml file, got {spec!r}")
    if not path.is_file():
        raise ValueError(f"--sensors: no such file: {spec}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"--sensors {path.name}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(KINDS))
    if unknown:
        raise ValueError(
            f"--sensors {path.name}: unknown sensor {unknown[0]!r}; expected {', '.join(KINDS)}"
        )
    suite = []
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ValueError(f"--sensors {path.name}: [{name}] must be a table")
        try:
            suite.append(_sensor(name, table))
        except ValueError as exc:
            raise ValueError(f"--sensors {path.name}: [{name}] {exc}") from None
    if not suite:
        raise ValueError(f"--sensors {path.name}: no sensor in it (use --sensors ideal)")
    return Sensors(tuple(suite), seed, path.name)


def _sensor(name: str, table: dict) -> Sensor:
    indices = KINDS[name][0]
    n = len(indices)
    unknown = sorted(set(table) - {"rate_hz", "sigma", "bias"})
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r}; expected rate_hz, sigma, bias")
    rate = _number(table.get("rate_hz", DEFAULT_RATE_HZ), "rate_hz")
    if not 0 < rate <= 1 / DT + 1e-9:
        raise ValueError(
            f"rate_hz must be in (0, {1 / DT:g}] (a sensor samples at the plant's step times)"
        )
    sigma = _per_component(table.get("sigma", DEFAULT_SIGMA[name]), "sigma", n)
    if any(s < 0 for s in sigma):
        raise ValueError("sigma must be >= 0")
    bias = _per_component(table.get("bias", 0.0), "bias", n)
    return Sensor(name, indices, rate, sigma, bias)


def _number(v, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{key} must be a finite number")
    return float(v)


def _per_component(v, key: str, n: int) -> tuple:
    if isinstance(v, list):
        if len(v) != n:
            raise ValueError(f"{key} must be one number or a list of {n}")
        return tuple(_number(x, key) for x in v)
    return (_number(v, key),) * n


def fed_sensors(spec: str, seed: int = 0) -> Sensors:
    """The sensors whose readings an estimator gets for ``--sensors spec``: the suite, or
    for ``ideal`` every sensor without noise."""
    return load_sensors(spec, seed) or Sensors(ideal_suite(), seed, "ideal")


def check_sensors(spec: str) -> str:
    """``--sensors``'s parser: the spec, once it loads."""
    load_sensors(spec)
    return spec
