"""The plant process: the simulated robot in oil, which owns the run's clock.

Every step it publishes ``reference``, ``truth`` and either ``state`` (ideal sensors, no
estimator: the controllers read the true state) or ``measurement`` (what the sensors give,
``common.model.sensors``, for the estimator, which publishes the state), waits for the
controllers' final
plans (``plant.clock``), applies what ``plant.core.Coverage`` gives of them (their plans;
late or missing ones shifted, then the safe hold) through allocation and saturation,
integrates one period and publishes ``thrust``. A lockstep plan that does not come within
``--plan-timeout`` ends the run with an error naming the controller furthest behind. A
lockstep plant waits for the planner's windows (and for one it announced) as long as the
planner may take for one (``LOCKSTEP_WINDOW_S``: its optimisation has no wall limit), and
before each step for the planner's verdict on the state of the step before
(``target_check``: whether it re-plans from it), so that how fast the planner is never
changes the run.
"""

from __future__ import annotations

import time

import numpy as np

from common.bus.intake import Intake
from common.bus.keys import SUPERVISORS
from common.bus.messages import (
    EVENT,
    MEASUREMENT,
    REFERENCE,
    STATE,
    TARGET,
    TARGET_CHECK,
    MeasurementMessage,
    ReferenceMessage,
    StateMessage,
    ThrustMessage,
    TruthMessage,
)
from common.bus.transport import Inbox, faults_from_args
from common.control import registry
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.model.plant_params import load_plant_params
from common.model.sensors import fed_sensors
from common.process import heartbeat
from common.process.lifecycle import ProcessConfig, node_process, process_parser
from common.reference.windows import LOCKSTEP_WINDOW_S

from .book import PlanBook
from .clock import LockstepClock, RealtimeClock
from .core import Coverage, PlantError, PlantSimulator
from .targets import TargetBook


def build_parser():
    """The command line: the role, the run's settings, the Zenoh flags, what to wait for."""
    description = (
        "The simulated robot in oil: owns the clock, applies the controllers' plans, "
        "publishes the state. It takes the run's settings as launch.py passes them."
    )
    ap = process_parser("plant", description, ["plant"])
    ap.add_argument(
        "--wait-for",
        default="recorder",
        metavar="ROLES",
        help="comma-separated roles besides the controllers to wait for ('' for none; "
        "default recorder)",
    )
    return ap


def run(config: ProcessConfig) -> int:
    """Wait for the run's processes and the planner's first window, step the clock to the
    end."""
    cfg = config.run
    params = RobotParams()
    true = load_plant_params(cfg.plant_params)  # the robot simulated; the controllers' is params
    sim = PlantSimulator(
        true.robot, INITIAL_STATE, DT, cfg.substeps, cfg.disturbance, true.time_constant
    )
    waits = set(cfg.controllers) | {r for r in config.args.wait_for.split(",") if r}
    waits.add("planner")
    if cfg.estimating:
        waits.add("estimator")
    faults = faults_from_args(config.args, "plant")
    with node_process("plant", cfg.robot, config.zenoh, faults, cfg.clock) as (node, stop):
        inbox = Inbox()
        book = PlanBook(inbox, cfg.controllers, cfg.horizon, params.tau_max, node)
        targets = TargetBook(cfg.horizon)
        restarting = Restarting()
        intake = Intake(inbox, None, None)
        try:
            node.subscribe(node.keys.plan_any, book.on_plan)
            node.subscribe(
                node.keys.target, lambda sample: intake.receive(sample, TARGET, targets.add)
            )
            if cfg.clock != "realtime":  # the planner's verdicts: lockstep only
                node.subscribe(
                    node.keys.target_check,
                    lambda sample: intake.receive(sample, TARGET_CHECK, targets.check),
                )
            node.subscribe(
                node.keys.event_any,
                lambda sample: intake.receive(
                    sample, EVENT, lambda m: on_event(targets, restarting, cfg.controllers, m)
                ),
            )
            keys = node.keys
            outputs = (keys.truth, keys.state, keys.measurement, keys.reference, keys.thrust)
            for key in outputs:
                node.publisher(key)
            node.declare_ready()
            missing = node.wait_alive(waits, cfg.startup_timeout, lambda: bool(stop))
            if stop:
                return 130
            if missing:
                text = f"not ready after {cfg.startup_timeout:g} s: {', '.join(sorted(missing))}"
                node.event("error", text, "error")
                return 1
            steps = int(round(cfg.duration / DT))
            stepper = Stepper(cfg, node, inbox, book, sim, targets, steps, stop, params)
            restarting.clock = stepper.clock
            return stepper.run()
        finally:
            book.close()  # the final rejection counts, before the session closes
            inbox.close()


class Restarting:
    """A supervisor's ``restarting`` of a controller: the lockstep clock waits for its
    successor's start (``ready_timeout``) on top of the plan timeout."""

    def __init__(self):
        self.clock = None  #: the Stepper's, once the steps begin

    def on_event(self, controllers, msg: dict) -> None:
        data = msg.get("data")
        if msg["source"] not in SUPERVISORS or not isinstance(data, dict):
            return
        wait = data.get("ready_timeout")
        if data.get("role") not in controllers or not isinstance(wait, (int, float)):
            return
        if self.clock is not None and 0 < wait < 10**6:
            self.clock.extend(wait + self.clock.plan_timeout)


def on_event(targets: TargetBook, restarting: Restarting, controllers, msg: dict) -> None:
    """The events the plant acts on: a supervisor's ``restarting``, the planner's
    ``target_pending``."""
    if msg["kind"] == "restarting":
        restarting.on_event(controllers, msg)
    else:
        on_planner_event(targets, msg)


def on_planner_event(targets: TargetBook, msg: dict) -> None:
    """The planner's ``target_pending``: a window it is planning from a step on."""
    data = msg.get("data")
    if msg["source"] != "planner" or msg["kind"] != "target_pending" or not isinstance(data, dict):
        return
    window, start = data.get("window"), data.get("from_step")
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (window, start)):
        return
    if start == -1 and 0 <= window < 10**9:  # withdrawn: it will not come
        targets.withdraw(window)
    elif 0 <= window < 10**9 and 0 <= start < 10**9:
        targets.announce(window, start)


class Stepper:
    """The run's steps, from the path to the finished event."""

    def __init__(
        self, cfg, node, inbox, book: PlanBook, sim: PlantSimulator, targets: TargetBook,
        steps: int, stop, params,
    ):  # fmt: skip
        self.cfg, self.node, self.inbox, self.book = cfg, node, inbox, book
        self.sim, self.targets, self.steps = sim, targets, steps
        self.stop, self.keys = stop, node.keys
        self.target_late = False
        if cfg.clock == "realtime":
            self.clock = RealtimeClock(inbox, stop, cfg.plan_timeout, cfg.deadline)
        else:
            self.clock = LockstepClock(inbox, stop, cfg.plan_timeout)
        self.controllers = [registry.controller(c) for c in book.controllers]
        # their plans, shifted plans, then the safe hold
        # (the safe hold is the plant's own controller: it has the controllers' model)
        self.cover = Coverage(params, registry.inputs_of(book.controllers))
        self.target_now = None  #: (x_ref, u_ref) of the step being applied
        self.final_rounds: dict = {}  #: controller -> round of its plan applied last step
        self.misses = 0
        # with an estimator the plant gives it the sensors' readings; else the true state
        if cfg.estimating:
            self.sensors = fed_sensors(cfg.sensors, cfg.seed)
            self.input_key = (self.keys.measurement, MEASUREMENT)
        else:
            self.sensors = None
            self.input_key = (self.keys.state, STATE)
        self.tau_cmd = np.zeros(6)  # the force commanded over the step before
        self.holding: set[str] = set()  # controllers under the safe hold
        self.late: set[str] = set()  # controllers in a run of deadline misses

    def run(self) -> int:
        K = self.steps
        if not self.wait_target(0, self.cfg.startup_timeout):
            return self.stopped(0) if self.stop else self.no_target(0)
        self.announce()
        for k in range(K + 1):
            self.clock.tick(k, self.node)
            heartbeat.step(k * DT)
            if self.stop:
                return self.stopped(k)
            if not self.wait_target(k, 0.0 if self.clock.timed(k) else self.target_timeout):
                if self.stop:
                    return self.stopped(k)
                if not self.clock.timed(k) and self.targets.unchecked(k):
                    return self.unchecked(k)
                if self.targets.covers(k):  # an announced window that never came
                    self.targets.forget_pending()
                    text = f"a window the planner announced did not come by step {k}"
                    self.node.event("target_late", text, "warning", k, k * DT)
                elif not self.clock.timed(k):
                    return self.no_target(k)
                else:
                    self.late_target(k)
            if k == K:
                self.publish_inputs(k, final=True)
                break
            window, state = self.publish_inputs(k)

            def resend(window=window, state=state):
                self.node.publish(self.keys.reference, REFERENCE, {**window, "resent": True})
                key, mtype = self.input_key
                self.node.publish(key, mtype, {**state, "resent": True})

            self.clock.wait_plans(k, self.book.complete, resend)
            if self.stop:
                return self.stopped(k)
            code = self.apply(k, state)
            if code is not None:
                return code
        rejected = dict(self.inbox.rejected)
        data = {"steps": K, "deadline_misses": self.misses, "rejected_messages": rejected}
        text = f"{K} steps done, {self.misses} deadline misses"
        self.node.event("finished", text, seq=K, t=K * DT, data=data)
        return 0

    @property
    def target_timeout(self) -> float:
        """Lockstep: how long the plant waits for step k's target (a window not yet
        planned, or one the planner announced) before the run fails, s: as long as the
        planner may take for a window, which has no wall limit there (the plant going on
        with the old target instead would make the run depend on the planner's speed)."""
        return max(self.cfg.plan_timeout, LOCKSTEP_WINDOW_S)

    def wait_target(self, k: int, timeout: float) -> bool:
        """Wait (at most ``timeout`` s) until the planner's windows cover step k's horizon
        and, in lockstep, a window the planner announced from step k or before is here."""
        t_end = time.monotonic() + timeout
        here = self.targets.covers if self.clock.timed(k) else self.targets.ready
        while not here(k):
            left = t_end - time.monotonic()
            if self.stop or left <= 0:
                return False
            heartbeat.beat()
            self.targets.changed.wait(min(left, 0.1))
            self.targets.changed.clear()
        return True

    def unchecked(self, k: int) -> int:
        text = (
            f"the planner did not check the state of step {k - 1} against the target "
            f"within {self.target_timeout:g} s"
        )
        self.node.event("error", text, "error", k, k * DT)
        return 1

    def no_target(self, k: int) -> int:
        text = f"no target from the planner for step {k} (its horizon) in time"
        self.node.event("error", text, "error", k, k * DT)
        return 1

    def late_target(self, k: int) -> None:
        """Realtime: the planner is behind; the horizon holds its last sample (once said)."""
        if self.target_late:
            return
        self.target_late = True
        text = f"the planner's target does not reach step {k}'s horizon: its last sample held"
        self.node.event("target_late", text, "warning", k, k * DT)

    def announce(self) -> None:
        """The started event."""
        K, cfg = self.steps, self.cfg
        names = self.book.controllers
        data = {
            "steps": K,
            "clock": cfg.clock,
            "disturbance": cfg.disturbance,
            "horizon": cfg.horizon,
            "target": cfg.target,
            "reference": cfg.reference,
            "controllers": names,
            "plant_params": cfg.plant_params,
            "sensors": cfg.sensors,
            "seed": cfg.seed,
            "estimator": "ekf" if cfg.estimating else "none",
            "thruster_time_constant_s": self.sim.time_constant,
        }
        text = f"{K} steps of {DT:g} s, {cfg.clock} clock, controllers {','.join(names)}"
        self.node.event("started", text, data=data)

    def stopped(self, k: int) -> int:
        self.node.event("stopped", f"stopped by signal at step {k}", "warning", k, k * DT)
        return 130

    def publish_inputs(self, k: int, final: bool = False) -> tuple[dict | None, dict]:
        """The reference window (not after the last step), the truth, and the state or the
        measurement of step k (the one sent of the two)."""
        t, x = k * DT, self.sim.x
        window = None
        xr, ur, eta_ref, nu_ref, target = self.targets.window(k)
        self.target_now = (xr[0], ur[0])  # what a safe hold follows at step k
        if not final:
            msg = ReferenceMessage(
                seq=k,
                t=t,
                target=target,
                x_ref=xr.tolist(),
                u_ref=ur.tolist(),
                final_rounds=dict(self.final_rounds),
                held={c: 1 for c in sorted(self.holding)},
            )
            window = self.node.send(self.keys.reference, msg)
            self.targets.forget_before(k)
        now = dict(seq=k, t=t, eta=x[:6].tolist(), nu=x[6:].tolist())
        now.update(eta_ref=eta_ref.tolist(), nu_ref=nu_ref.tolist())
        w = np.asarray(self.sim.disturbance(t), dtype=float)
        self.node.send(self.keys.truth, TruthMessage(**now, disturbance=w.tolist()))
        if self.sensors is not None:  # the estimator's input
            stamp = time.time_ns()
            readings = self.sensors.sample(k, x)
            msg = MeasurementMessage(
                seq=k,
                t=t,
                **readings,
                sampled_ns={name: stamp for name in readings},
                tau_cmd=self.tau_cmd.tolist(),
                final=final,
            )
            return window, self.node.send(self.keys.measurement, msg)
        # what the controllers use: the true state (sensors ideal, no estimator)
        state = StateMessage(**now, final=final)
        return window, self.node.send(self.keys.state, state)

    def apply(self, k: int, state: dict) -> int | None:
        """Apply step k's plans (covering missing ones, or failing the run in lockstep);
        an exit code if the run ends here."""
        t, x = k * DT, self.sim.x
        got = {c: self.inbox.get(("plan", k, c)) for c in self.book.controllers}
        missing = [c for c, p in got.items() if p is None]
        if missing and not self.clock.timed(k):
            return self.no_plan(k)
        samples = {
            c.name: None if got[c.name] is None else c.samples(got[c.name]["u"])
            for c in self.controllers
        }
        u5, out = self.cover.command(k, x, samples, self.target_now)
        self.account(k, missing, out)
        received = [p["_recv_ns"] for p in got.values() if p is not None]
        # what the agents' next round 0 plans on: the rounds of the plans applied
        self.final_rounds = {c: p["round"] for c, p in got.items() if p is not None}
        plans_in = max(received) if not missing else time.time_ns()  # last in, or the deadline
        try:
            res = self.sim.step(u5, t)
        except PlantError as exc:
            self.node.event("error", str(exc), "error", k, t)
            return 1
        self.tau_cmd = res.tau_cmd
        alloc = res.allocation
        thrust = ThrustMessage(
            seq=k,
            t=t,
            u_cmd=u5.tolist(),
            thrusts=alloc.thrusts.tolist(),
            tau=alloc.tau.tolist(),
            disturbance=res.disturbance.tolist(),
            saturated=alloc.saturated,
            state_stamp_ns=state["stamp_ns"],
            plans_in_ns=plans_in,
            deadline_miss={c: 1 for c in missing},
            fallback={c: 1 for c in out},
            plan_recv_ns={c: p["_recv_ns"] for c, p in got.items() if p is not None},
        )
        self.node.send(self.keys.thrust, thrust)
        self.book.step_done(k)
        self.clock.applied(k)
        return None

    def no_plan(self, k: int) -> int:
        laggards, rounds = self.book.laggards(k)
        detail = ", ".join(f"{c} {'none' if r < 0 else f'round {r}'}" for c, r in rounds.items())
        text = (
            f"no plan from {', '.join(laggards)} for step {k} within "
            f"{self.cfg.plan_timeout:g} s (last received: {detail})"
        )
        self.node.event("error", text, "error", k, k * DT, data={"rounds": rounds})
        return 1

    def account(self, k: int, missing: list, out: list) -> None:
        """Events for the deadline misses, and for the safe hold engaged and released."""
        t, ev = k * DT, self.node.event
        for c in missing:
            self.misses += 1
            if c in out:
                covered = "the safe hold (its plans ran out)"
            else:
                covered = f"its plan of step {self.cover.last[c][0]} shifted"
            text = f"{c}: no plan for step {k} by the deadline; applying {covered}"
            first = c not in self.late  # on stderr once per run of misses
            self.late.add(c)
            ev("deadline_miss", text, "warning", k, t, data={"controller": c}, stderr=first)
        self.late.intersection_update(missing)
        for c in sorted(set(out) - self.holding):
            text = (
                f"{c}: no plan left to apply; the plant's safe hold takes its inputs (it "
                "follows the target while other controllers plan, else holds depth, level "
                "attitude and heading and brakes surge)"
            )
            ev("fallback", text, "warning", k, t, data={"controller": c})
        for c in sorted(self.holding - set(out)):
            text = f"{c}: plans again, safe hold released for it"
            ev("recovered", text, "info", k, t, data={"controller": c})
        self.holding = set(out)
