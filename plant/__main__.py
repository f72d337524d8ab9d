"""The plant process: ``python -m plant plant --robot rov0 --duration 40 ...``.

Owns the clock. In ``--clock lockstep`` it publishes ``reference`` and ``state`` for step
k, waits for every controller's final plan for step k, applies the first input of each
through allocation and saturation, integrates one period and publishes ``thrust``. A plan
that does not come within ``--plan-timeout`` ends the run with a clear error.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np

from common.bus import messages as M
from common.bus.admission import Gate, receiver_max_bytes
from common.bus.keys import CONTROLLERS, check_robot
from common.bus.messages import (
    PATH,
    PLAN,
    REFERENCE,
    STATE,
    THRUST,
    MessageError,
    decode_on_key,
    number_array,
)
from common.bus.node import Node, die_with_parent, log
from common.bus.rejections import RejectionReporter
from common.bus.transport import (
    Inbox,
    add_zenoh_args,
    config_from_args,
    faults_from_args,
    open_session,
)
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.process.cli import Parser, fraction, int_in, positive_float, run_entry_point
from common.reference.path import load_path
from common.reference.run import build_run_reference, default_cache_dir

from .core import DISTURBANCES, Coverage, PlantError, PlantSimulator

#: lockstep: while waiting for plans the plant re-sends the step's state this often, s
RESEND_S = 1.0
SUBSYSTEM_ORDER = ("surge", "heave", "roll", "pitch", "yaw")
#: which of the actuated inputs [X, Z, K, M, N] each controller decides
INPUTS_OF = {
    **{n: [i] for i, n in enumerate(SUBSYSTEM_ORDER)},
    "cmpc": [0, 1, 2, 3, 4],
    "bsc": [0, 1, 2, 3, 4],
}


def build_parser() -> Parser:
    ap = Parser(
        prog="plant",
        description="Simulated robot in oil: owns the clock, applies plans, publishes state.",
    )
    ap.add_argument("role", choices=["plant"], help="process role (shown by ps)")
    ap.add_argument(
        "--robot", default="rov0", help="robot name, the key prefix dmpc/<robot>/ (default rov0)"
    )
    ap.add_argument(
        "--reference", default="helix", help="'helix' or a CSV file with header t,x,y,z"
    )
    ap.add_argument("--duration", type=positive_float, default=40.0, help="simulated time, s")
    ap.add_argument(
        "--horizon",
        type=int_in(1, 100),
        default=6,
        help="controllers' horizon N (reference window length)",
    )
    ap.add_argument(
        "--target",
        choices=["feasible", "kinematic"],
        default="feasible",
        help="what the controllers track",
    )
    ap.add_argument("--disturbance", choices=sorted(DISTURBANCES), default="none")
    ap.add_argument(
        "--controllers",
        default=",".join(SUBSYSTEM_ORDER),
        help="comma-separated controllers whose plans are awaited",
    )
    ap.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="lockstep: wait for every plan; realtime: tick on the wall clock every 0.1 s",
    )
    ap.add_argument(
        "--deadline",
        type=fraction,
        default=0.8,
        help="realtime: a plan must arrive within this fraction of the period after the state",
    )
    ap.add_argument(
        "--plan-timeout",
        type=positive_float,
        default=10.0,
        help="lockstep: seconds to wait for a plan before failing",
    )
    ap.add_argument(
        "--startup-timeout",
        type=positive_float,
        default=120.0,
        help="seconds to wait for every process to be ready",
    )
    ap.add_argument(
        "--wait-for",
        default="recorder",
        help="comma-separated other roles to wait for before starting ('' for none)",
    )
    ap.add_argument(
        "--substeps", type=int_in(1, 1000), default=10, help="RK4 sub-steps per control period"
    )
    ap.add_argument(
        "--cache-dir", default=str(default_cache_dir()), help="cache of feasible references"
    )
    add_zenoh_args(ap)
    return ap


class PlanBook:
    """Final plans by (seq, controller), validated against the limits before use.

    Hostile input (``on_plan``): a plan that does not decode, comes from a controller not
    in the run or on another controller's key, has inputs of the wrong shape, non-finite
    or beyond the limits, is older than the step before the plant's (``stale_seq``),
    further ahead than the next step (``future_seq``, no agent can be: it plans for a
    state the plant has published), or fills a (seq, round, controller) slot, or the final
    plan of (seq, controller), that is filled already (``duplicate``: the first one wins)
    is counted in the inbox by reason and key, and never filed. With a ``node``, the
    counts are published as ``rejected`` events (``common.bus.rejections``)."""

    def __init__(self, inbox: Inbox, controllers, horizon: int, tau_max, node: Node | None = None):
        self.controllers = list(controllers)
        self.N = horizon
        self.inbox = inbox
        self.tau_max = np.asarray(tau_max)
        self.step = 0  #: the step the plant waits for (the newest asked of ``complete``)
        self._lock = threading.Lock()  # check-then-file of one plan at a time
        self.gate = Gate(
            inbox.reject, max_bytes=receiver_max_bytes(horizon)
        )  # size, then each publisher's budget
        self.reporter = (
            RejectionReporter(node, inbox.rejections, lambda: (self.step, self.step * DT))
            if node is not None
            else None
        )

    def on_plan(self, sample) -> None:
        recv = time.time_ns()
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            on_key = key.rsplit("/", 1)[-1]  # the key alone rules out a controller not in the run
            if on_key not in self.controllers:
                raise MessageError(
                    f"plan: on the key of {on_key[:64]!r}, not a controller of this run",
                    M.UNKNOWN_CONTROLLER,
                )
            msg = decode_on_key(key, sample.payload, PLAN)  # its controller is the key's
            name = msg["controller"]
            self._check_inputs(name, msg["u"])
            seq, rnd = msg["seq"], msg["round"]
            with self._lock:
                if seq < self.step - 1:
                    raise MessageError(
                        f"plan: seq {seq} of {name} is older than step {self.step - 1}", M.STALE_SEQ
                    )
                if seq > self.step + 1:
                    raise MessageError(
                        f"plan: seq {seq} of {name} is ahead of step {self.step + 1}", M.FUTURE_SEQ
                    )
                if self.inbox.get(("seen", seq, rnd, name)) is not None or (
                    msg["final"] and self.inbox.get(("plan", seq, name)) is not None
                ):
                    if msg.get("resent"):  # the sender's own re-send: the first copy is in
                        return
                    raise MessageError(
                        f"plan: a second plan of {name} for step {seq} round {rnd}", M.DUPLICATE
                    )
                self.inbox.put(("seen", seq, rnd, name), True)
                self.inbox.put(
                    ("round", seq, name), max(rnd, self.inbox.get(("round", seq, name)) or 0)
                )
                if msg["final"]:
                    msg["_recv_ns"] = recv
                    self.inbox.put(("plan", seq, name), msg)
        except MessageError as exc:
            self.inbox.reject(exc.reason, key)

    def _check_inputs(self, name: str, u) -> None:
        """u: N numbers for a subsystem, N lists of 5 for cmpc, 5 numbers for bsc; JSON
        numbers (no bools), finite, within the input limits."""
        if name not in INPUTS_OF:
            raise MessageError(
                f"plan: controller {name!r} not supported by this plant", M.UNKNOWN_CONTROLLER
            )
        idx = INPUTS_OF[name]
        shape = (5,) if name == "bsc" else (self.N,) if len(idx) == 1 else (self.N, len(idx))
        number_array("plan.u", u, shape, self.tau_max[idx])

    def close(self) -> None:
        """Publish the final rejection counts (if any; before the node closes)."""
        if self.reporter is not None:
            self.reporter.close()

    def complete(self, seq: int):
        self.step = max(self.step, seq)  # the plant asks for step seq: it has published it
        plans = [self.inbox.get(("plan", seq, c)) for c in self.controllers]
        return plans if all(p is not None for p in plans) else None

    def step_done(self, seq: int) -> None:
        """Step ``seq`` is applied: forget the plans of steps before ``seq - 1``. Not of
        ``seq - 1``: until the plant asks for step ``seq + 1`` its stale rule still takes
        them, so their slots must still be there for a copy to be a duplicate (forgotten
        a step early, a copy that came while the plant waited for the next tick was filed
        as new, uncounted: more of them the slower the machine)."""
        self.inbox.discard_before(seq - 1)

    def laggards(self, seq: int) -> tuple[list, dict]:
        """The controllers furthest behind in step seq, and every controller's last round
        received for it (-1: nothing)."""
        rounds = {c: self.inbox.get(("round", seq, c)) for c in self.controllers}
        rounds = {c: (-1 if r is None else r) for c, r in rounds.items()}
        low = min(rounds.values())
        return [c for c, r in rounds.items() if r == low], rounds


def main(cfg) -> int:
    die_with_parent()
    robot = check_robot(cfg.robot)
    params = RobotParams()
    controllers = [c for c in cfg.controllers.split(",") if c]
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r}")
    waits = [r for r in cfg.wait_for.split(",") if r]
    path = load_path(cfg.reference)
    t0 = time.perf_counter()
    ref = build_run_reference(
        params, path, INITIAL_STATE, DT, cfg.duration, cfg.horizon, cfg.target, cfg.cache_dir
    )
    log(
        "plant",
        f"reference '{path.name}' ({cfg.target}) ready in {time.perf_counter() - t0:.1f} s, {ref.steps} steps",
    )
    sim = PlantSimulator(params, INITIAL_STATE, DT, cfg.substeps, cfg.disturbance)
    faults = faults_from_args(cfg, "plant")
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    with open_session(config_from_args(cfg)) as session:
        node = Node(session, robot, "plant", faults)
        inbox = Inbox()
        book = PlanBook(inbox, controllers, cfg.horizon, params.tau_max, node)
        try:
            node.subscribe(node.keys.plan_any, book.on_plan)
            for key in (node.keys.state, node.keys.reference, node.keys.thrust, node.keys.path):
                node.publisher(key)
            node.declare_ready()
            missing = node.wait_alive(
                set(controllers) | set(waits), cfg.startup_timeout, lambda: stop["flag"]
            )
            if stop["flag"]:
                return 130
            if missing:
                node.event(
                    "error",
                    f"not ready after {cfg.startup_timeout:g} s: {', '.join(sorted(missing))}",
                    "error",
                )
                return 1
            return run(cfg, node, inbox, book, sim, ref, stop)
        finally:
            book.close()  # the final rejection counts, before the session closes
            inbox.close()
            node.close()


def run(cfg, node: Node, inbox: Inbox, book: PlanBook, sim: PlantSimulator, ref, stop) -> int:
    """Step the clock: lockstep (wait for every plan) or realtime (tick every dt; a plan
    not in by the deadline is replaced by that controller's previous plan, shifted)."""
    keys = node.keys
    K = ref.steps
    realtime = cfg.clock == "realtime"
    misses = 0
    cover = Coverage(sim.params, INPUTS_OF)  # plans, shifted plans, then the safe hold
    holding: set[str] = set()  # controllers under the safe hold
    late: set[str] = set()  # controllers in a run of deadline misses
    node.publish(
        keys.path,
        PATH,
        {
            "seq": 0,
            "t": 0.0,
            "points": ref.eta_ref[: K + 1, :3].tolist(),
            "target_points": ref.x_target[: K + 1, :3].tolist(),
            "dt": DT,
        },
    )
    node.event(
        "started",
        f"{K} steps of {DT:g} s, {cfg.clock} clock, controllers {','.join(book.controllers)}",
        data={
            "steps": K,
            "clock": cfg.clock,
            "disturbance": cfg.disturbance,
            "horizon": cfg.horizon,
            "target": ref.target,
            "reference": cfg.reference,
            "controllers": book.controllers,
        },
    )
    t_start = time.monotonic() + 0.05
    for k in range(K + 1):
        t = k * DT
        if realtime:  # wait for the tick (interruptibly)
            tick = t_start + t
            behind = time.monotonic() - tick
            if behind > DT and k > 1:  # more than a period late (starved): the clock slips, so
                t_start += behind  # that this step still gets its deadline (not zero)
                tick += behind
                node.event(
                    "clock_slip",
                    f"the plant was {behind * 1e3:.0f} ms behind its clock at step {k}; the clock slips by that much",
                    "warning",
                    k,
                    t,
                    data={"behind_s": behind},
                )
            inbox.wait_for(lambda: stop["flag"], max(0.0, tick - time.monotonic()))
        if stop["flag"]:
            node.event("stopped", f"stopped by signal at step {k}", "warning", k, t)
            return 130
        x = sim.x
        final = k == K
        if not final:
            xr, ur = ref.window(k)
            window = node.publish(
                keys.reference,
                REFERENCE,
                {
                    "seq": k,
                    "t": t,
                    "target": ref.target,
                    "x_ref": xr.tolist(),
                    "u_ref": ur.tolist(),
                },
            )
        state = node.publish(
            keys.state,
            STATE,
            {
                "seq": k,
                "t": t,
                "eta": x[:6].tolist(),
                "nu": x[6:].tolist(),
                "eta_ref": ref.eta_ref[k].tolist(),
                "nu_ref": ref.nu_ref[k].tolist(),
                "final": final,
            },
        )
        if final:
            break
        # step 0 is Algorithm 1's initialisation (every agent solves the centralised problem):
        # the plant waits for it as in lockstep, then starts the wall clock
        timed = realtime and k > 0
        if timed:
            inbox.wait_for(
                lambda: book.complete(k) or stop["flag"],
                max(0.0, tick + cfg.deadline * DT - time.monotonic()),
            )
        else:  # lockstep: re-send the step's inputs every second, for a controller that (re)joins late
            give_up = time.monotonic() + cfg.plan_timeout
            while (
                not inbox.wait_for(
                    lambda: book.complete(k) or stop["flag"],
                    min(RESEND_S, max(0.0, give_up - time.monotonic())),
                )
                and time.monotonic() < give_up
            ):
                node.publish(keys.reference, REFERENCE, {**window, "resent": True})
                node.publish(keys.state, STATE, {**state, "resent": True})
        if stop["flag"]:
            node.event("stopped", f"stopped by signal at step {k}", "warning", k, t)
            return 130
        got = {c: inbox.get(("plan", k, c)) for c in book.controllers}
        missing = [c for c, p in got.items() if p is None]
        if missing and not timed:
            laggards, rounds = book.laggards(k)
            detail = ", ".join(
                f"{c} {'none' if r < 0 else f'round {r}'}" for c, r in rounds.items()
            )
            node.event(
                "error",
                f"no plan from {', '.join(laggards)} for step {k} within {cfg.plan_timeout:g} s (last received: {detail})",
                "error",
                k,
                t,
                data={"rounds": rounds},
            )
            return 1
        # kept as samples over the horizon: bsc sends one sample of 5
        u5, out = cover.command(
            k,
            x,
            {
                c: (None if p is None else [p["u"]] if c == "bsc" else p["u"])
                for c, p in got.items()
            },
        )
        miss = {c: 1 for c in missing}
        for c in missing:
            misses += 1
            covered = (
                "the safe hold (its plans ran out)"
                if c in out
                else f"its plan of step {cover.last[c][0]} shifted"
            )
            first = c not in late  # say it on stderr once per run of misses
            late.add(c)
            node.event(
                "deadline_miss",
                f"{c}: no plan for step {k} by the deadline; applying {covered}",
                "warning",
                k,
                t,
                data={"controller": c},
                stderr=first,
            )
        late.intersection_update(missing)
        for c in sorted(set(out) - holding):
            node.event(
                "fallback",
                f"{c}: no plan left to apply; the plant's safe hold takes its inputs (hold depth, level attitude, heading, brake surge)",
                "warning",
                k,
                t,
                data={"controller": c},
            )
        for c in sorted(holding - set(out)):
            node.event(
                "recovered",
                f"{c}: plans again, safe hold released for it",
                "info",
                k,
                t,
                data={"controller": c},
            )
        holding = set(out)
        received = [p["_recv_ns"] for p in got.values() if p is not None]
        plans_in = max(received) if not missing else time.time_ns()  # last plan in, or the deadline
        try:
            res = sim.step(u5, t)
        except PlantError as exc:
            node.event("error", str(exc), "error", k, t)
            return 1
        node.publish(
            keys.thrust,
            THRUST,
            {
                "seq": k,
                "t": t,
                "u_cmd": u5.tolist(),
                "thrusts": res.allocation.thrusts.tolist(),
                "tau": res.allocation.tau.tolist(),
                "disturbance": res.disturbance.tolist(),
                "saturated": res.allocation.saturated,
                "state_stamp_ns": state["stamp_ns"],
                "plans_in_ns": plans_in,
                "deadline_miss": miss,
                "fallback": {c: 1 for c in out},
                "plan_recv_ns": {c: p["_recv_ns"] for c, p in got.items() if p is not None},
            },
        )
        book.step_done(k)
        if k == 0:
            t_start = time.monotonic() - DT  # tick 1 is now
    rejected = dict(inbox.rejected)
    node.event(
        "finished",
        f"{K} steps done, {misses} deadline misses",
        seq=K,
        t=K * DT,
        data={"steps": K, "deadline_misses": misses, "rejected_messages": rejected},
    )
    return 0


if __name__ == "__main__":
    run_entry_point("plant", build_parser(), main)
