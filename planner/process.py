"""The planner process: the controllers' target, computed a window ahead of the plant.

It subscribes to ``state`` (what the controllers use: it never reads the truth), to
``reference`` (its ``held``: which controllers the plant's safe hold has), to ``event``
(the run's end) and to ``path/request``, and publishes ``target``
windows (``common.reference.windows``) and, with each, ``path`` (the user's path and the
target over the window, for display).
Before the plant steps it sends the first two windows, again every second until the
first state comes (a window sent before the plant subscribed is not lost). Then, whenever
the plant has entered the newest window's kept part, it plans the next one (on a thread,
``Planning``; none from the run's last step on), so one window always lies ahead. In
lockstep it answers every state with a ``target_check``, its verdict, which the plant
waits for before its next step. When the state is further than ``REPLAN_M`` from the target,
the next window starts from the state (at most one every ``REPLAN_EVERY_S``; a replan that
does not succeed leaves the target as it was, and is tried again ``REPLAN_RETRY_S`` later
from the newest state, continuing its iterate). While every controller is under the
plant's safe hold, the window starts as far ahead as the replan takes (``held_step``),
from where the hold will have brought the robot by then (``plant.core.held_course``), and
the path resumes from its point nearest the robot (the path waits for a held robot): the
plant keeps the hold until the target is back at the robot.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np

from common.bus import messages as M
from common.bus.intake import Intake, ends_run
from common.bus.messages import (
    EVENT,
    PATH_REQUEST,
    REFERENCE,
    STATE,
    PathMessage,
    TargetCheckMessage,
    TargetMessage,
)
from common.bus.transport import Inbox, faults_from_args
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.process import heartbeat
from common.process.lifecycle import ProcessConfig, log, node_process, process_parser
from common.reference.feasible import thrust_demand
from common.reference.path import PathError, SampledPath, check_samples, load_path, waypoint_path
from common.reference.run import code_cache_dir
from common.reference.windows import (
    FALLBACK_KEEP,
    LOCKSTEP_WINDOW_S,
    WINDOW_CPU_S,
    WINDOW_WALL_S,
    Planner,
    Window,
)
from plant.core import PlantError, held_course

#: the state further than this from the target (position) starts a window from the state, m
REPLAN_M = 0.10
#: a replan from a robot that every controller's hold has stopped resumes the path from
#: its point nearest the robot, looked for back to the hold's start and this much before, s
REWIND_S = 2.0
#: after a replan, the next one waits at least this long: the replanned target joins the
#: path over the ramp (5 s) and the controllers close the gap meanwhile, s
REPLAN_EVERY_S = 5.0
#: after a replan that did not succeed (its iterations, or the realtime planner's time
#: limits, cut it short) the next one may come this soon (the run's time,
#: counted in steps); it goes on from the last one's iterate, s
REPLAN_RETRY_S = 1.0
#: how long one window's solve may keep the loop from beating: on the wall clock IPOPT's
#: wall limit and the setting up of the window around it; in lockstep, where a window has
#: no wall limit (the plant waits for it: the run is the same however busy the machine),
#: ``LOCKSTEP_WINDOW_S``, a bound for a machine many times slower than this one, s
SOLVE_BUSY_S = WINDOW_WALL_S + 2.0
LOCKSTEP_SOLVE_BUSY_S = LOCKSTEP_WINDOW_S
#: a target further than this from the user's path somewhere is a warning, m
TARGET_DEVIATION_M = 0.01


def build_parser():
    description = (
        "The online planner: the controllers' target, a window of it ahead of the plant at a "
        "time, re-planned from the robot's state when the robot is far from it. It takes the "
        "run's settings as launch.py passes them."
    )
    return process_parser("planner", description, ["planner"])


def run(config: ProcessConfig) -> int:
    cfg = config.run
    t0 = time.perf_counter()
    planner = make_planner(cfg)
    first = planner.first(INITIAL_STATE)  # the next one is solved on the loop's thread
    took = time.perf_counter() - t0
    log(
        "planner",
        f"target '{cfg.reference}' ({cfg.target}): first window ready in {took:.1f} s "
        f"({planner.commit * DT:g} s kept of {planner.steps * DT:g} s solved each)",
    )
    demand = thrust_demand(RobotParams(), planner.segments[0].path, cfg.duration, DT)
    if demand.worst > 1:
        log("planner", f"warning: '{cfg.reference}': {demand.text()}")
    inbox = Inbox()
    faults = faults_from_args(config.args, "planner")
    with node_process("planner", cfg.robot, config.zenoh, faults, cfg.clock) as (node, stop):
        stop.on_stop(inbox.close)
        io = PlannerIO(inbox, node, cfg.controllers)
        node.subscribe(node.keys.state, io.on_state)
        node.subscribe(node.keys.event_any, io.on_event)
        node.subscribe(node.keys.reference, io.on_reference)
        node.subscribe(node.keys.path_request, io.on_request)
        for key in (node.keys.target, node.keys.target_check, node.keys.path):
            node.publisher(key)
        node.declare_ready()
        if demand.worst > 1:
            data = {"ratio": demand.worst, "horizontal": demand.horizontal,
                    "vertical": demand.vertical}  # fmt: skip
            node.event("path_infeasible", demand.text(), "warning", data=data, stderr=False)
        try:
            lockstep = cfg.clock != "realtime"
            steps = int(round(cfg.duration / DT))
            Planning(node, io, planner, stop, cfg.target, [first], lockstep, steps).run()
            return 130 if stop else 0
        finally:
            io.intake.close()
            inbox.close()


def make_planner(cfg) -> Planner:
    """The run's planner (feasible or kinematic windows of the run's path). Only on the wall
    clock has a window's optimisation time limits (``WINDOW_CPU_S`` of processor time,
    ``WINDOW_WALL_S`` of wall time); a ``Planner`` has none unless given them. A lockstep
    plant waits for its windows, and a limit there would make the target depend on the
    machine's load (found: a 30 s lockstep run beside other work tracked 49 cm off, its
    windows cut short)."""
    realtime = cfg.clock == "realtime"
    return Planner(
        RobotParams(), load_path(cfg.reference), DT, cfg.horizon, target=cfg.target,
        wall_s=WINDOW_WALL_S if realtime else None, cpu_s=WINDOW_CPU_S if realtime else None,
        cache_dir=code_cache_dir(cfg.cache_dir),
    )  # fmt: skip


#: path requests waiting at most; more are rejected as rate_limited
MAX_PENDING_REQUESTS = 4


class PlannerIO:
    """The callbacks of the planner's subscriptions (Zenoh's threads): the newest state,
    the path requests not yet taken."""

    def __init__(self, inbox: Inbox, node, controllers=()):
        self.inbox = inbox
        self.controllers = frozenset(controllers)  #: the run's controllers
        self.newest: dict | None = None
        self.requests: list[dict] = []
        self.request_key = node.keys.path_request
        self.arrivals: deque = deque(maxlen=50)  # (seq, monotonic s) of the newest states
        #: the controllers whose inputs the plant's safe hold had at the newest step
        #: (``reference.held``: every step says it whole, so one lost is made up by the next)
        self.held: frozenset = frozenset()
        self._held_seq = -1
        self.changed = threading.Event()
        self.ended = threading.Event()
        self._lock = threading.Lock()
        self.intake = Intake(inbox, None, node, self._step)

    def _step(self) -> tuple[int, float]:
        k = self.newest["seq"] if self.newest else 0
        return k, k * DT

    def on_state(self, sample) -> None:
        self.intake.receive(sample, STATE, self._file)

    def _file(self, msg: dict) -> None:
        with self._lock:
            if self.newest is None or msg["seq"] > self.newest["seq"]:
                self.newest = msg
                self.arrivals.append((msg["seq"], time.monotonic()))
        self.changed.set()

    def on_reference(self, sample) -> None:
        self.intake.receive(sample, REFERENCE, self._file_reference)

    def _file_reference(self, msg: dict) -> None:
        with self._lock:
            if msg["seq"] > self._held_seq:
                self._held_seq = msg["seq"]
                self.held = frozenset(msg.get("held") or {})

    @property
    def all_held(self) -> bool:
        """Whether the safe hold has every controller's inputs (the robot is held still)."""
        with self._lock:
            return bool(self.controllers) and self.controllers <= self.held

    def on_request(self, sample) -> None:
        self.intake.receive(sample, PATH_REQUEST, self._file_request)

    def _file_request(self, msg: dict) -> None:
        with self._lock:
            if len(self.requests) >= MAX_PENDING_REQUESTS:
                self.inbox.reject(M.RATE_LIMITED, self.request_key)
                return
            self.requests.append(msg)
        self.changed.set()

    def take_requests(self) -> list[dict]:
        with self._lock:
            out, self.requests = self.requests, []
            return out

    def on_event(self, sample) -> None:
        self.intake.receive(sample, EVENT, self._on_event)

    def _on_event(self, msg: dict) -> None:
        if ends_run(msg):
            self.ended.set()
            self.changed.set()

    def state(self) -> dict | None:
        with self._lock:
            return self.newest

    def steps_per_s(self) -> float:
        """How fast the plant steps (over the newest states; lockstep runs ahead of the
        wall clock), steps/s; 1 / DT until it has stepped a while."""
        with self._lock:
            if len(self.arrivals) < 2:
                return 1.0 / DT
            (k0, t0), (k1, t1) = self.arrivals[0], self.arrivals[-1]
        return (k1 - k0) / (t1 - t0) if t1 > t0 else 1.0 / DT


class Planning:
    """The planner's loop: windows ahead of the plant, and re-plans.

    A window ahead (it continues the target: it does not depend on the state) is solved on
    a thread of its own, so that the loop keeps checking the states meanwhile (CasADi
    lets go of the interpreter while IPOPT iterates). Everything else that solves (a
    replan, a path request) first waits for that solve: the ``Planner`` does one thing at a
    time. In lockstep the loop checks every state in order and answers each with a
    ``target_check`` before it solves anything from it; the plant waits for that verdict
    before its next step, so a replan's step and its state are those of the run, however
    busy the machine is."""

    def __init__(
        self, node, io: PlannerIO, planner: Planner, stop, target: str, first, lockstep: bool,
        steps: int,
    ):  # fmt: skip
        self.node, self.io, self.planner, self.stop = node, io, planner, stop
        self.target = target
        #: how long a solve may keep the loop from beating (the window's wall limit's)
        limited = planner.problem is None or planner.problem.wall_s is not None
        self.busy_s = SOLVE_BUSY_S if limited else LOCKSTEP_SOLVE_BUSY_S
        #: lockstep: every state is checked, and the verdict sent (``target_check``)
        self.verdicts = lockstep
        #: the run's last step: a window from it or later is never flown (the one before
        #: reaches its horizon), so none is planned (one still being solved when the run
        #: ends would be in one recording and not in another)
        self.steps = steps
        self.sent: list[Window] = []
        self.deviating = False
        self.last_replan = -(10**9)
        #: (step, state) since which every controller is held (the hold holds that pose)
        self.held_at: tuple[int, np.ndarray] | None = None
        self.checked = -1  #: the newest step whose state was checked
        self._ahead: threading.Thread | None = None  #: the window ahead being solved
        self._ahead_from = 0  #: its first step (the loop waits for it when the plant is there)
        self._ahead_index = 0  #: its number (the checks do not see it until then)
        self._ahead_error: BaseException | None = None
        for w in first:
            self.send(w)
        if self.planner.last.end < self.steps:
            self.solve_ahead()  # the next window while the run starts (it needs it later)

    def run(self) -> None:
        resend_at = time.monotonic() + 1.0
        while not self.stop and not self.io.ended.is_set():
            heartbeat.beat()
            if self._ahead_error is not None:
                raise self._ahead_error
            self.io.changed.wait(0.2)
            self.io.changed.clear()
            state = self.io.state()
            if state is None:  # the plant has not stepped: the first windows again
                if time.monotonic() >= resend_at:
                    for w in self.sent[-2:]:
                        self.send(w, again=True)
                    resend_at = time.monotonic() + 1.0
                continue
            if state.get("final"):
                return
            k = state["seq"]
            if k <= self.checked:
                continue  # (a lockstep plant sends the next state after the verdict)
            self.checked = k
            heartbeat.step(state["t"])
            if self._ahead is not None and k >= self._ahead_from:
                self.settle()  # the plant is in it: from here on the checks use it
            for req in self.io.take_requests():
                self.settle()
                with heartbeat.busy(self.busy_s):  # checking a path is a solve's work too
                    now = self.newer_state(k)
                    self.request(self.join_step(now["seq"] if now else k), req)
            x = np.concatenate([state["eta"], state["nu"]])
            if not self.io.all_held:
                self.held_at = None
            elif self.held_at is None:
                self.held_at = (k, x)
            if self.far(k, x):
                self.replan(k, x)
            else:
                self.verdict(k, -1)
            last = self.planner.last
            if self._ahead is None and last.k0 <= k and last.end < self.steps:
                self.solve_ahead()  # the plant is in the newest window: the next one

    def verdict(self, k: int, window: int) -> None:
        """Lockstep: the plant may go on to step k + 1 (with ``window`` >= 0, once that
        window, planned from step k + 1, has come)."""
        if self.verdicts:
            msg = TargetCheckMessage(seq=k, t=k * DT, window=window)
            self.node.send(self.node.keys.target_check, msg)

    def replan(self, k: int, x: np.ndarray) -> None:
        """A window from state x of step k, from step k + 1 on (the plant waits for it
        there, in lockstep); with every controller held, from ``held_step(k)`` on, from
        where the hold brings the robot. One that does not succeed is withdrawn."""
        self.settle()
        now = self.newer_state(k)  # (realtime: the plant went on meanwhile)
        if now is not None:
            k, x = now["seq"], np.concatenate([now["eta"], now["nu"]])
        self.last_replan = k
        k0, resume = k + 1, None
        if self.io.all_held:
            k0 = self.held_step(k)
            since, engaged = self.held_at or (k, x)
            try:
                x = held_course(self.planner.params, x, k0 - k, DT, engaged)
            except PlantError:  # (a model that leaves its domain: from where it is)
                k0 = k + 1
            resume = self.planner.nearest_time(k0, x[:3], (k0 - since) * DT + REWIND_S)
        self.announce(k0)
        self.verdict(k, self.planner.count)
        with heartbeat.busy(self.busy_s):
            w = self.planner.replan(k0, x, resume)
        if w is not None:
            self.send(w)
            if resume is not None:
                text = (
                    f"the robot is held: from step {k0} the path resumes from t = "
                    f"{resume:.1f} s of it, its point nearest where the hold brings the robot"
                )
                log("planner", text)
            if k0 > k + 1:  # from the held robot: if it came too late, again soon
                self.last_replan = k0 + round((REPLAN_RETRY_S - REPLAN_EVERY_S) / DT)
            return
        # the announced window will not come: the plant stops waiting for it
        failed = self.planner.failed
        text = (
            f"the replan from step {k0} did not succeed ({failed.status}, "
            f"{failed.solve_s:.1f} s): the target stays; "
            f"tried again in {REPLAN_RETRY_S:g} s if the robot is still far off"
        )
        data = {"status": failed.status, "solve_s": failed.solve_s}
        self.node.event("replan_failed", text, "warning", k, k * DT, data=data)
        self.withdraw(self.planner.count)
        # tried again soon (from its iterate), not a whole replan period later
        self.last_replan = k - round((REPLAN_EVERY_S - REPLAN_RETRY_S) / DT)

    def solve_ahead(self) -> None:
        """The next window, continuing the target, solved and sent on a thread of its own
        (``settle`` waits for it)."""

        def work():
            try:
                self.send(self.planner.ahead())
            except BaseException as exc:  # noqa: BLE001 - raised again in the loop
                self._ahead_error = exc

        self._ahead_from, self._ahead_index = self.planner.last.end, self.planner.count
        self._ahead = threading.Thread(target=work, name="planner-ahead", daemon=True)
        self._ahead.start()

    def settle(self) -> None:
        """Wait for the window ahead being solved (the loop beats meanwhile)."""
        if self._ahead is None:
            return
        with heartbeat.busy(self.busy_s):
            self._ahead.join()
        self._ahead = None
        if self._ahead_error is not None:
            raise self._ahead_error

    def newer_state(self, k: int) -> dict | None:
        """On the wall clock the newest state if it is newer than step k (the loop waited
        for a solve meanwhile), else None; always None in lockstep (the plant waits for
        the verdict on step k)."""
        now = None if self.verdicts else self.io.state()
        if now is None or now.get("final") or now["seq"] <= k:
            return None
        return now

    def join_step(self, k: int) -> int:
        """The step a new path starts at, the state being at step k: as far ahead as the
        plant steps while the joining window is solved, so that it is there before the
        plant (a realtime plant that gets it later switches when it comes). On the wall
        clock that is the window's wall-time cap (IPOPT returns by then, however busy the
        machine); in lockstep three times the slowest window sent (a join is harder). And
        0.5 s for the bus."""
        solve_s, cap = self.slowest_s(), self.cap_s()
        return self.lead_step(k, 3 * solve_s if cap is None else max(3 * solve_s, cap))

    def held_step(self, k: int) -> int:
        """The step a replan from the held robot starts at, the state being at step k: three
        times the slowest window sent ahead, within the wall-time cap. A replan that comes
        later still finds the robot held (the plant holds it until the target is back at
        it); the hold is not kept longer than the solve for a machine that is not busy."""
        lead_s = 3 * self.slowest_s()
        cap = self.cap_s()
        return self.lead_step(k, lead_s if cap is None else min(lead_s, cap))

    def slowest_s(self) -> float:
        """The slowest window sent, s (0.5 s before any has been timed)."""
        return max([w.solve_s for w in self.sent] + [0.5])

    def cap_s(self) -> float | None:
        """A window's wall-time cap (on the wall clock), s; None in lockstep."""
        return self.planner.problem.wall_s if self.planner.problem is not None else None

    def lead_step(self, k: int, lead_s: float) -> int:
        """Step k plus as many steps as the plant takes in ``lead_s`` and 0.5 s for the bus,
        with the target planned that far."""
        lead = math.ceil(self.io.steps_per_s() * (lead_s + 0.5)) + 1
        while k + lead > self.planner.last.end:  # the target planned that far first
            self.send(self.ahead())
            now = self.newer_state(k)
            k = now["seq"] if now else k
        return k + lead

    def request(self, k0: int, req: dict) -> None:
        """A path request: the rest of the run follows its path from step k0, joined from
        the target there; answered with ``path_accepted`` or ``path_rejected``."""
        n = req["seq"]
        name = req.get("name") or f"request {n}"
        try:
            path = requested_path(req, self.planner.target_at(k0)[:3], name)
            demand = thrust_demand(self.planner.params, path, path.end_time, DT)
            if demand.worst > 1:
                raise PathError(demand.text())
        except PathError as exc:
            self.io.inbox.reject(M.BAD_PATH, self.node.keys.path_request)
            data = {"request": n, "reason": M.BAD_PATH, "text": str(exc)}
            self.node.event("path_rejected", f"{name}: {exc}", "warning", k0, k0 * DT, data=data)
            return
        self.announce(k0)
        clock = req.get("clock") or "joined"
        try:
            with heartbeat.busy(self.busy_s):
                w, begin = self.planner.new_path(k0, path, clock)
        except PathError as exc:  # (a bad clock, or a path that ends before it is reached)
            self.withdraw(self.planner.count)
            self.io.inbox.reject(M.BAD_PATH, self.node.keys.path_request)
            data = {"request": n, "reason": M.BAD_PATH, "text": str(exc)}
            self.node.event("path_rejected", f"{name}: {exc}", "warning", k0, k0 * DT, data=data)
            return
        if begin > k0:
            how = (
                f"a {(begin - k0) * DT:.1f} s transfer from the target from step {k0}, then "
                f"followed from step {begin} (t = {begin * DT:.1f} s)"
            )
        else:
            how = f"followed from step {k0} (t = {k0 * DT:.1f} s), joined from the target"
        ends = begin * DT + path.end_time - (0.0 if clock == "joined" else (begin - k0) * DT)
        late = f"; it ends at t = {ends:.1f} s, after the run" if ends > self.steps * DT else ""
        gap = float(np.linalg.norm(path.position(0.0)[0] - self.planner.target_at(k0)[:3]))
        data = {"request": n, "from_step": k0, "begins_step": begin, "begins_s": begin * DT,
                "transfer_s": (begin - k0) * DT, "start_gap_m": gap, "clock": clock,
                "end_s": path.end_time}  # fmt: skip
        self.node.event("path_accepted", f"{name}: {how}{late}", "info", k0, k0 * DT, data=data)
        self.send(w)

    def ahead(self) -> Window:
        """The next window, continuing the target, solved here (the loop says it is busy)."""
        self.settle()
        with heartbeat.busy(self.busy_s):
            return self.planner.ahead()

    def withdraw(self, window: int) -> None:
        """``target_pending`` withdrawn: the window announced will not come."""
        data = {"window": window, "from_step": -1}
        text = f"window {window} will not come"
        self.node.event("target_pending", text, "info", data=data, stderr=False)

    def announce(self, k0: int) -> None:
        """``target_pending``: the next window, from step k0, is being planned (a lockstep
        plant waits for it there; a realtime one goes on)."""
        data = {"window": self.planner.count, "from_step": k0}
        text = f"window {self.planner.count} from step {k0} is being planned"
        self.node.event("target_pending", text, "info", k0, k0 * DT, data=data, stderr=False)

    def far(self, k: int, x: np.ndarray) -> bool:
        """Whether the state at step k is far enough from the target to plan from it."""
        w = self.covering(k)
        if w is None or k - self.last_replan < REPLAN_EVERY_S / DT:
            return False
        gap = float(np.linalg.norm(x[:3] - w.x[k - w.k0, :3]))
        if gap <= REPLAN_M:
            return False
        text = (
            f"the robot is {100 * gap:.1f} cm from its target at step {k}; the target is "
            f"planned again from its state (beyond {100 * REPLAN_M:g} cm)"
        )
        self.node.event("replan", text, "warning", k, k * DT, data={"gap_m": gap})
        return True

    def covering(self, k: int) -> Window | None:
        """The newest kept window with step k in it, of those the loop has settled (not
        the one being solved: whether that is done yet is a matter of time)."""
        newest = self._ahead_index if self._ahead is not None else math.inf
        kept = self.planner.kept
        return next((w for w in reversed(kept) if w.k0 <= k <= w.end and w.index < newest), None)

    def send(self, w: Window, again: bool = False) -> None:
        msg = TargetMessage(
            seq=w.k0,
            t=w.k0 * DT,
            window=w.index,
            reason=w.reason,
            status=w.status,
            target=self.target,
            kept=min(self.planner.commit if w.ok else FALLBACK_KEEP, len(w.u)),
            x=w.x.tolist(),
            u=w.u.tolist(),
            eta_ref=w.eta_ref.tolist(),
            nu_ref=w.nu_ref.tolist(),
            solve_ms=1000 * w.solve_s,
        )
        self.node.send(self.node.keys.target, msg)
        path = PathMessage(
            seq=w.k0,
            t=w.k0 * DT,
            points=w.eta_ref[:, :3].tolist(),
            target_points=w.x[:, :3].tolist(),
            dt=DT,
        )
        self.node.send(self.node.keys.path, path)
        if again:
            return
        self.sent = (self.sent + [w])[-2:]
        if not w.ok:
            text = f"window {w.index} from step {w.k0}: {w.status}; the best continuation is used"
            self.node.event("window_failed", text, "warning", w.k0, w.k0 * DT,
                            data={"window": w.index, "status": w.status})  # fmt: skip
        self.check_deviation(w)

    def check_deviation(self, w: Window) -> None:
        """A ``target_deviation`` warning when the kept part of a window leaves the user's
        path by more than ``TARGET_DEVIATION_M`` somewhere (once for windows in a row that
        do): tracking the target is then not tracking the path. The start, where the
        target joins the path from the robot at rest, is such a place."""
        keep = min(self.planner.commit, len(w.u)) + 1
        dev = w.deviation()[:keep]
        off = np.flatnonzero(dev > TARGET_DEVIATION_M)
        if off.size == 0:
            self.deviating = False
            return
        if self.deviating:
            return
        self.deviating = True
        data = {"max_m": float(dev.max()), "t_from": float((w.k0 + off[0]) * DT)}
        text = (
            f"the controllers' target leaves the path by up to {100 * dev.max():.2f} cm "
            f"(beyond {100 * TARGET_DEVIATION_M:g} cm from t = {data['t_from']:.1f} s)"
        )
        self.node.event("target_deviation", text, "warning", w.k0, w.k0 * DT, data=data)


def requested_path(req: dict, start, name: str):
    """The path of a (decoded) path request: its ``points`` (t from its receipt), or its
    ``waypoints`` at ``speed`` from ``start`` (the target's position). PathError with a
    one-line reason if it has neither or both, or its samples are not a path."""
    points, waypoints, speed = req.get("points"), req.get("waypoints"), req.get("speed")
    if (points is None) == (waypoints is None):
        raise PathError("a path request has points or waypoints (with a speed), not both")
    if points is not None:
        arr = np.asarray(points, dtype=float).reshape(-1, 4)
        check_samples(arr[:, 0], arr[:, 1:], "path request")
        return SampledPath(arr[:, 0], arr[:, 1:], name)
    if speed is None or not speed > 0:
        raise PathError("path request: waypoints need a positive speed (m/s)")
    if len(waypoints) < 1:
        raise PathError("path request: no waypoints")
    return waypoint_path(start, waypoints, speed, name)
