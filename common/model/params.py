"""Physical parameters of the robot and the thruster geometry (SI units).

Values from Wei et al., Sensors 2023, Section 5.1. The paper calls its hydrodynamic
coefficients "non-dimensional" but gives no scaling; like its own simulation, we use them
as SI values (kg, kg/s, kg/m, kg·m², ...). Added-mass and damping coefficients are
positive magnitudes. Values the paper does not give (z_B, thruster geometry, per-thruster
limits) are documented assumptions; see docs/model.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Names of the actuated generalised-force components, in the order the controllers use.
ACTUATED = ("X", "Z", "K", "M", "N")
#: Index of each actuated component in the 6-vector tau = [X, Y, Z, K, M, N].
ACTUATED_INDEX = (0, 2, 3, 4, 5)
STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")


@dataclass(frozen=True)
class ThrusterGeometry:
    """Thruster layout (body frame, m).

    T1, T2 are horizontal, thrusting along body x, at (0, -L3, 0) and (0, +L3, 0).
    T3, T4, T5 are vertical, thrusting along body z (down positive), at (+L2, -L4, 0),
    (+L2, +L4, 0) and (-L1, 0, 0): an equilateral triangle of side ``side`` by default.
    """

    L1: float = 0.2 / math.sqrt(3.0)  #: aft vertical thruster T5 distance behind the origin, m
    L2: float = 0.2 / (
        2.0 * math.sqrt(3.0)
    )  #: fore vertical thrusters T3/T4 ahead of the origin, m
    L3: float = 0.1  #: horizontal thrusters T1/T2 lateral offset, m
    L4: float = 0.1  #: fore vertical thrusters T3/T4 lateral offset, m
    #: per-thruster thrust limit, N (T1..T5). Chosen so the whole box of generalised-force
    #: limits is reachable by pseudo-inverse allocation (see docs/model.md): they bind only
    #: under disturbance or faults.
    thrust_max: tuple = (45.0, 45.0, 52.0, 52.0, 52.0)

    def positions(self) -> np.ndarray:
        """Thruster positions r_i in the body frame, shape (5, 3), m."""
        return np.array(
            [
                [0.0, -self.L3, 0.0],
                [0.0, +self.L3, 0.0],
                [+self.L2, -self.L4, 0.0],
                [+self.L2, +self.L4, 0.0],
                [-self.L1, 0.0, 0.0],
            ]
        )

    def directions(self) -> np.ndarray:
        """Unit thrust directions in the body frame, shape (5, 3)."""
        return np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0]])

    def input_matrix(self) -> np.ndarray:
        """Physical input matrix B_T (6x5): tau = B_T @ T, from force and r x F."""
        r, d = self.positions(), self.directions()
        return np.vstack([d.T, np.cross(r, d).T])


@dataclass(frozen=True)
class RobotParams:
    """Rigid-body, hydrodynamic and actuator parameters of the robot in oil (SI)."""

    m: float = 3.249  #: mass, kg
    b: float = 3.245  #: buoyancy expressed as a mass, kg (B = b g0)
    Ix: float = 0.023  #: roll inertia, kg m^2
    Iy: float = 0.030  #: pitch inertia, kg m^2
    Iz: float = 0.013  #: yaw inertia, kg m^2
    g0: float = 9.81  #: gravity, m/s^2
    z_B: float = -0.02  #: centre of buoyancy below the origin (negative: above), m
    #: added mass magnitudes [Xu', Yv', Zw', Kp', Mq', Nr'] (kg, kg, kg, kg m^2 x3)
    added_mass: tuple = (33.44, 57.37, 58.80, 0.061, 0.064, 0.041)
    #: linear damping magnitudes [Xu, Yv, Zw, Kp, Mq, Nr] (kg/s, kg m^2/s)
    linear_damping: tuple = (19.55, 17.22, 39.48, 0.2359, 0.2435, 0.1609)
    #: quadratic damping magnitudes [X|u|u, ..., N|r|r] (kg/m, kg m^2)
    quadratic_damping: tuple = (2.45, 9.31, 2.59, 0.0041, 0.0043, 0.0002)
    #: generalised-force limits of the actuated components [X, Z, K, M, N] (N, N m)
    tau_max: tuple = (8.0, 10.0, 5.0, 8.0, 8.0)
    geometry: ThrusterGeometry = field(default_factory=ThrusterGeometry)

    @property
    def mass_diag(self) -> np.ndarray:
        """Diagonal of M = M_RB + M_A: [m11..m66]."""
        rb = np.array([self.m, self.m, self.m, self.Ix, self.Iy, self.Iz])
        return rb + np.asarray(self.added_mass)

    @property
    def W(self) -> float:
        """Weight, N."""
        return self.m * self.g0

    @property
    def B(self) -> float:
        """Buoyancy, N."""
        return self.b * self.g0


#: Initial state of the paper's simulation: at rest at (0.5, 0, 0), level, heading north.
INITIAL_STATE = (0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: The paper's sampling period, s.
DT = 0.1
