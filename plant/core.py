"""The plant core: a pure step function and the paper's disturbance. No networking here.

The plant integrates the same CasADi model the controllers use, with RK4 in ``substeps``
sub-steps of the control period (finer than the controllers' prediction), the thrusters'
allocation and per-thruster saturation in the loop, and the disturbance re-evaluated at
every sub-step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from common.model.allocation import AllocationResult, ThrustAllocator
from common.model.disturbance import make_disturbance, no_disturbance
from common.model.dynamics import (
    NX,
    actuated,
    current_step_function,
    inverse_dynamics,
    plant_step_function,
    rotation_matrix,
)
from common.model.params import DT, RobotParams

#: the plant stops the run if |phi| or |theta| exceeds this (J2 is singular at pi/2), rad
ATTITUDE_LIMIT = 1.45


class PlantError(RuntimeError):
    """The simulated robot left the model's domain (non-finite state or |theta| ~ pi/2)."""


def step(
    params: RobotParams,
    x,
    tau_thrusters,
    t0: float,
    dt: float,
    substeps: int,
    disturbance=no_disturbance,
    current=None,
) -> np.ndarray:
    """Integrate x over [t0, t0 + dt] with the thrusters' generalised force (6, held; or
    one row of 6 per sub-step) plus the disturbance (re-evaluated at each sub-step's
    midpoint), in a world-frame ``current`` (3, m/s; None: still oil). Pure: x_next."""
    h = dt / substeps
    x = np.asarray(x, dtype=float)
    tau = np.broadcast_to(np.asarray(tau_thrusters, dtype=float), (substeps, 6))
    still = current is None or not np.any(current)
    if still:
        F = plant_step_function(params, h, 1)
    else:  # integrate the velocity relative to the oil, then back to the robot's own
        Fc, vc = current_step_function(params, h, 1), np.asarray(current, dtype=float)
        x = relative_to_oil(x, vc)
    for i in range(substeps):
        w = disturbance(t0 + (i + 0.5) * h)
        x = np.asarray(F(x, tau[i] + w) if still else Fc(x, tau[i] + w, vc)).ravel()
    return x if still else relative_to_oil(x, -vc)


def relative_to_oil(x, vc) -> np.ndarray:
    """The state with its linear body velocity less the current's (-vc: the inverse)."""
    x = np.array(x, dtype=float)
    x[6:9] -= rotation_matrix(*x[3:6]).T @ np.asarray(vc, dtype=float)
    return x


def lagged_thrusts(T0, T_cmd, time_constant: float, dt: float, substeps: int):
    """First-order thruster lag over one period, the command held: the thrusts at its end
    and each sub-step's mean thrust (substeps x 5), both exact for the lag."""
    T0, T_cmd = np.asarray(T0, dtype=float), np.asarray(T_cmd, dtype=float)
    if time_constant <= 0:
        return T_cmd.copy(), np.tile(T_cmd, (substeps, 1))
    h = dt / substeps
    a = math.exp(-h / time_constant)
    mean_gain = time_constant / h * (1.0 - a)  # the mean of the decaying part over a sub-step
    means, T = [], T0
    for _ in range(substeps):
        means.append(T_cmd + (T - T_cmd) * mean_gain)
        T = T_cmd + (T - T_cmd) * a
    return T, np.array(means)


@dataclass
class StepResult:
    x_next: np.ndarray
    allocation: AllocationResult
    disturbance: np.ndarray  #: the disturbance at the start of the step (6)
    #: the force the thrusters were commanded, after allocation and saturation, before
    #: their lag (6): what the robot's own computer knows it asked for
    tau_cmd: np.ndarray | None = None


class PlantSimulator:
    """The robot in oil: allocation, saturation, thruster lag, disturbance and RK4
    integration. ``params`` are the true robot's (the controllers may have another model);
    ``time_constant``: the thrusters' first-order lag, s (0: ideal)."""

    def __init__(
        self,
        params: RobotParams,
        x0,
        dt: float,
        substeps: int = 10,
        disturbance: str = "none",
        time_constant: float = 0.0,
    ):
        env = make_disturbance(disturbance)  # ValueError (one line) on a bad spec
        self.params = params
        self.dt = dt
        self.substeps = substeps
        self.disturbance = env.force
        self.current = np.asarray(env.current, dtype=float)  #: world-frame current, m/s
        self.allocator = ThrustAllocator(params.geometry)
        self.time_constant = time_constant
        self.thrusts = np.zeros(5)  #: the thrusters' actual thrusts, N (lag's state)
        self.x = np.asarray(x0, dtype=float).copy()
        if self.x.shape != (NX,):
            raise ValueError("initial state must have 12 components")

    def step(self, u5, t: float) -> StepResult:
        """Apply the actuated generalised forces u5 = [X, Z, K, M, N] for one period."""
        u5 = np.asarray(u5, dtype=float)
        if u5.shape != (5,) or not np.all(np.isfinite(u5)):
            raise PlantError(f"refusing non-finite or malformed command {u5!r}")
        tau6 = np.array([u5[0], 0.0, u5[1], u5[2], u5[3], u5[4]])
        alloc = self.allocator.allocate(tau6)
        tau_cmd = np.asarray(alloc.tau, dtype=float).copy()
        w0 = self.disturbance(t)
        end, means = lagged_thrusts(
            self.thrusts, alloc.thrusts, self.time_constant, self.dt, self.substeps
        )
        # each sub-step's mean generalised force (ideal thrusters: the command's, held)
        tau = means @ self.allocator.B.T if self.time_constant > 0 else alloc.tau
        x_next = step(
            self.params, self.x, tau, t, self.dt, self.substeps, self.disturbance, self.current
        )
        if not np.all(np.isfinite(x_next)):
            raise PlantError(f"state became non-finite at t = {t:.2f} s")
        if abs(x_next[3]) > ATTITUDE_LIMIT or abs(x_next[4]) > ATTITUDE_LIMIT:
            raise PlantError(
                f"attitude left the model's domain at t = {t:.2f} s "
                f"(phi = {x_next[3]:.2f}, theta = {x_next[4]:.2f} rad)"
            )
        self.x, self.thrusts = x_next, end
        if self.time_constant > 0:  # what the thrusters gave over the period, on average
            alloc = dataclasses.replace(alloc, tau=tau.mean(axis=0))
        return StepResult(x_next, alloc, w0, tau_cmd)


#: a held axis follows the controllers' target only while the robot is this close to it
#: (position), m: the planner plans the target again from the robot beyond 0.10 m. Found:
#: after every agent was stopped for 2 s the target was 45 cm ahead; two were back a second
#: before the other three, whose held axes then chased it at full surge and heave thrust,
#: and the robot rolled over (roll -1.2 rad, roll and yaw moments alternating at their
#: limits)
FOLLOW_GAP_M = 0.10
#: a held controller whose plans are back gets its inputs back after this long even if
#: the target is not back at the robot, s: the planner plans the target from the held
#: robot with a model that has no disturbance, and a force it does not know (a current,
#: a push in sway, which the hold does not resist) can keep the robot off that target
REJOIN_WAIT_S = 10.0


class SafeHold:
    """The plant's safe fallback for a controller whose plans have run out (``--clock
    realtime``: no plan for longer than its horizon). A PD law on the measured state, with
    natural frequencies ``omega`` (rad/s, critically damped) on the five actuated axes'
    masses including added mass, clipped to the limits, in one of two modes:

    * ``inputs``: hold the pose of the moment it was engaged: the depth there, roll and
      pitch level, the heading there, surge braked to rest; about the static trim (the
      input that holds that attitude at rest against the restoring forces). For when no
      controller plans: the robot stops.
    * ``follow``: keep to the controllers' target (its depth, attitude, heading and
      velocities) with the target's own input as feed-forward. For when the other
      controllers still plan and follow that target: an axis held level and still while
      they go on would pull the robot off the path (a pitch and yaw held for 15 s took it
      23 cm off), and it would come back to a target that had left it.

    The plant takes from it only the inputs of the controllers that are out; the others
    keep their plans. Released when every controller is back. A held axis follows only a
    target within ``FOLLOW_GAP_M`` of the robot; from a target further off (it ran on
    while every controller was out) it holds: following it is a chase at full thrust, and
    so is handing the axis back (``Coverage``)."""

    def __init__(self, params: RobotParams, omega=(1.0, 1.0, 2.0, 2.0, 2.0)):
        self.params = params
        m = np.asarray(params.mass_diag)[[0, 2, 3, 4, 5]]  # X, Z, K, M, N axes
        w = np.asarray(omega, dtype=float)
        self.kp = m * w**2
        self.kp[0] = 0.0  # surge: brake only, no position hold (it has no reference then)
        self.kd = 2.0 * m * w
        self.umax = np.asarray(params.tau_max, dtype=float)
        self.hold: np.ndarray | None = None  #: the held pose eta (6), None when released

    def engage(self, x) -> None:
        if self.hold is None:
            self.hold = np.asarray(x, dtype=float)[:6].copy()

    def release(self) -> None:
        self.hold = None

    def inputs(self, x) -> np.ndarray:
        """[X, Z, K, M, N] that hold the engaged pose from state x (finite, within limits)."""
        x = np.asarray(x, dtype=float)
        hold = self.hold if self.hold is not None else x[:6]
        eta, nu = x[:6], x[6:]
        phi, theta, psi = eta[3:6]
        level = np.array([eta[0], eta[1], eta[2], 0.0, 0.0, eta[5]])
        trim = actuated(inverse_dynamics(self.params, level, np.zeros(6), np.zeros(6)))
        depth_err_body = math.cos(phi) * math.cos(theta) * (hold[2] - eta[2])  # NED down -> body z
        heading_err = math.atan2(math.sin(hold[5] - psi), math.cos(hold[5] - psi))
        err = np.array([0.0, depth_err_body, -phi, -theta, heading_err])
        vel = nu[[0, 2, 3, 4, 5]]
        return self._clip(trim + self.kp * err - self.kd * vel)

    def follow(self, x, x_ref, u_ref) -> np.ndarray:
        """[X, Z, K, M, N] that keep state x on the target's state ``x_ref`` (12), its input
        ``u_ref`` (5) ahead (finite, within limits)."""
        x, x_ref = np.asarray(x, dtype=float), np.asarray(x_ref, dtype=float)
        eta, nu = x[:6], x[6:]
        phi, theta, psi = eta[3:6]
        depth_err_body = math.cos(phi) * math.cos(theta) * (x_ref[2] - eta[2])
        dpsi = x_ref[5] - psi
        heading_err = math.atan2(math.sin(dpsi), math.cos(dpsi))
        err = np.array([0.0, depth_err_body, x_ref[3] - phi, x_ref[4] - theta, heading_err])
        vel_err = (x_ref[6:] - nu)[[0, 2, 3, 4, 5]]
        return self._clip(np.asarray(u_ref, dtype=float) + self.kp * err + self.kd * vel_err)

    def _clip(self, u: np.ndarray) -> np.ndarray:
        u = np.where(np.isfinite(u), u, 0.0)
        return np.clip(u, -self.umax, self.umax)


def held_course(params: RobotParams, x, steps: int, dt: float, engaged=None) -> np.ndarray:
    """The state that ``SafeHold.inputs`` brings the robot to from state x after ``steps``
    periods (the model of ``params``, no disturbance), the hold engaged at state
    ``engaged`` (default x: the depth and heading it holds are that state's): where a
    robot held by the plant will be (the planner plans a target from there)."""
    sim, hold = PlantSimulator(params, x, dt, substeps=4), SafeHold(params)
    hold.engage(x if engaged is None else engaged)
    for k in range(max(0, steps)):
        sim.step(hold.inputs(sim.x), k * dt)
    return sim.x.copy()


class Coverage:
    """What the plant applies of each controller at step k: its step-k plan; without one,
    its last plan shifted to step k while that lasts; after that the safe hold's input. The
    command is always finite and within the limits. ``inputs_of``: controller -> the indices
    of [X, Z, K, M, N] it decides.

    A held controller whose plans come back gets its inputs back only once the robot is
    within ``FOLLOW_GAP_M`` of the target (or the plant has no target, or
    ``REJOIN_WAIT_S`` has passed since they came back): its plans chase a
    target that ran on without the robot, and the planner plans the target again from the
    held robot. Found: after every agent was stopped for 2 s the five came back to a target
    50 cm off, chased it, and rolled the robot over within 0.4 s (roll 1.24 rad, heave
    thrust +10 then -10 N, pitch and yaw moments at their limits)."""

    def __init__(self, params: RobotParams, inputs_of: dict, dt: float = DT):
        self.inputs_of = inputs_of
        self.held: set[str] = set()  #: the controllers under the hold at the last step
        self.rejoin_wait = round(REJOIN_WAIT_S / dt)
        self.back: dict[str, int] = {}  #: held controller -> the step its plans came back
        self.umax = np.asarray(params.tau_max, dtype=float)
        # one hold per controller: each holds the pose of the moment its own plans ran out
        self.holds = {c: SafeHold(params) for c in inputs_of}
        self._spare = SafeHold(params)  # for a non-finite sample (never expected)
        self.last: dict[
            str, tuple[int, list]
        ] = {}  #: controller -> (seq, samples) of its last plan

    def command(self, k: int, x, plans: dict, target=None) -> tuple[np.ndarray, list]:
        """plans: controller -> its step-k samples (a list over the horizon, each a number or
        a list for several inputs) or None; ``target``: (x_ref, u_ref), the controllers'
        target at step k, if the plant has it. Returns (u5, controllers under the safe
        hold): while some controller still plans and the target is within
        ``FOLLOW_GAP_M``, a held one's inputs follow it (``SafeHold.follow``); else each
        holds its pose."""
        u5 = np.zeros(5)
        out = []
        near = target is not None and (
            np.linalg.norm(np.subtract(x[:3], target[0][:3])) <= FOLLOW_GAP_M
        )
        for c, u in plans.items():
            if u is not None:
                self.last[c] = (k, u)
            seq0, samples = self.last.get(c, (k, []))
            if k - seq0 >= len(samples):
                out.append(c)
                self.back.pop(c, None)
            elif c in self.held and target is not None and not near:
                back = self.back.setdefault(c, k)
                if k - back < self.rejoin_wait:
                    out.append(c)
                else:
                    u5[self.inputs_of[c]] = samples[k - seq0]
            else:
                u5[self.inputs_of[c]] = samples[k - seq0]
        self.held = set(out)
        self.back = {c: b for c, b in self.back.items() if c in self.held}
        following = near and len(out) < len(plans)
        for c in plans:
            hold = self.holds[c]
            if c in out:
                hold.engage(x)
                u = hold.follow(x, *target) if following else hold.inputs(x)
                u5[self.inputs_of[c]] = u[self.inputs_of[c]]
            else:
                hold.release()
        if not np.all(np.isfinite(u5)):
            self._spare.release()
            self._spare.engage(x)
            u5 = np.where(np.isfinite(u5), u5, self._spare.inputs(x))
        return np.clip(u5, -self.umax, self.umax), out
