"""Thrust allocation: generalised force <-> thrusts of T1..T5, with saturation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.model.params import ThrusterGeometry


@dataclass(frozen=True)
class AllocationResult:
    """Thrusts after saturation (N), the generalised force they apply (6, N / N m),
    and whether any thruster hit its limit."""

    thrusts: np.ndarray
    tau: np.ndarray
    saturated: bool


class ThrustAllocator:
    """Pseudo-inverse allocation ``T = (B^T B)^-1 B^T tau`` with per-thruster saturation.

    ``B`` is the physical input matrix (6x5, rows X, Y, Z, K, M, N). Y is not actuated:
    its row of B is zero, so the sway component of a requested tau is ignored.
    """

    def __init__(self, geometry: ThrusterGeometry):
        self.geometry = geometry
        self.B = geometry.input_matrix()
        self.pinv = np.linalg.pinv(self.B)
        self.limits = np.asarray(geometry.thrust_max, dtype=float)

    def allocate(self, tau6) -> AllocationResult:
        """Thrusts for the requested 6-vector tau (body frame), saturated per thruster."""
        tau6 = np.asarray(tau6, dtype=float)
        if tau6.shape != (6,) or not np.all(np.isfinite(tau6)):
            raise ValueError(f"tau must be 6 finite numbers, got {tau6!r}")
        raw = self.pinv @ tau6
        thrusts = np.clip(raw, -self.limits, self.limits)
        saturated = bool(np.any(np.abs(raw) > self.limits * (1 + 1e-12)))
        return AllocationResult(thrusts=thrusts, tau=self.B @ thrusts, saturated=saturated)
