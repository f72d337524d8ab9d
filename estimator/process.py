"""The estimator process: the sensors' readings in, the state the controllers use out.

It subscribes to ``measurement`` (the plant's sensors, every step, with the force the
thrusters were commanded over the step before) and publishes ``state`` for every step:
the EKF's estimate of the pose and velocity, its estimate of the disturbance force
(``d_hat``) and their standard deviations (``estimator.core``). It never reads the truth.
A measurement re-sent by the plant (it still waits for that step's plans) is answered
with the same state again; a step whose measurement never came is predicted over without
an update.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from common.bus.intake import Intake, ends_run, file_step_input
from common.bus.messages import EVENT, MEASUREMENT, STATE, StateMessage
from common.bus.transport import Inbox, faults_from_args
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.model.sensors import KINDS, fed_sensors
from common.process import heartbeat
from common.process.lifecycle import ProcessConfig, log, node_process, process_parser

from .core import AdaptiveEKF, make_estimator


def build_parser():
    description = (
        "The state and disturbance estimator (an EKF on the model): the sensors' readings in, "
        "the state the controllers use out. It takes the run's settings as launch.py passes them."
    )
    return process_parser("estimator", description, ["estimator"])


def run(config: ProcessConfig) -> int:
    cfg = config.run
    sensors = fed_sensors(cfg.sensors, cfg.seed)
    settings = cfg.mpc_settings()
    t0 = time.perf_counter()
    ekf = make_estimator(RobotParams(), DT, settings.substeps, sensors.suite)
    took = time.perf_counter() - t0
    names = ", ".join(s.name for s in sensors.suite)
    models = " and ".join(f"({bw:g}, {trend:g})" for bw, trend in ekf.agilities)
    log(
        "estimator",
        f"EKF on {sensors.name} sensors ({names}) ready in {took:.1f} s; the force estimate "
        f"follows at (bandwidth, trend) {models} rad/s",
    )
    inbox = Inbox()
    faults = faults_from_args(config.args, "estimator")
    with node_process("estimator", cfg.robot, config.zenoh, faults, cfg.clock) as (node, stop):
        stop.on_stop(inbox.close)
        io = EstimatorIO(inbox, node)
        node.subscribe(node.keys.measurement, io.on_measurement)
        node.subscribe(node.keys.event_any, io.on_event)
        node.publisher(node.keys.state)
        node.declare_ready()
        try:
            Estimation(node, inbox, ekf, stop, io.ended).run()
            return 130 if stop else 0
        finally:
            io.intake.close()
            inbox.close()


class EstimatorIO:
    """The callbacks of the estimator's subscriptions (Zenoh's threads)."""

    def __init__(self, inbox: Inbox, node):
        self.inbox = inbox
        self.newest = -1
        self._lock = threading.Lock()
        self.intake = Intake(inbox, None, node, self._step)  # each type's own cap
        self.ended = threading.Event()  #: the plant's end of the run has come

    def _step(self) -> tuple[int, float]:
        step = max(self.newest, 0)
        return step, step * DT

    def on_measurement(self, sample) -> None:
        self.intake.receive(sample, MEASUREMENT, self._file)

    def _file(self, msg: dict) -> None:
        seq = msg["seq"]
        with self._lock:
            if not file_step_input(self.inbox, "measurement", msg, self.newest):
                return
            self.newest = max(self.newest, seq)
            self.inbox.put(("measurement", seq), msg)

    def on_event(self, sample) -> None:
        self.intake.receive(sample, EVENT, self._on_event)

    def _on_event(self, msg: dict) -> None:
        # the plant's end follows its final measurement, but on another key: the two may
        # arrive in either order, so the end only stops a wait that finds nothing more
        if ends_run(msg):
            self.ended.set()


class Estimation:
    """The steps: each measurement in order through the filter, its state published."""

    def __init__(self, node, inbox: Inbox, ekf: AdaptiveEKF, stop, ended=None):
        self.node, self.inbox, self.ekf, self.stop = node, inbox, ekf, stop
        self.ended = ended or threading.Event()
        self.sent: dict | None = None  # the state of the step answered last
        self.tau = np.zeros(6)

    def run(self) -> None:
        k = 0
        while not self.stop:
            newest = max([s for s in self.inbox.seqs("measurement") if s >= k], default=k)

            def ready(k=k, newest=newest):
                resent = self.sent is not None and self.inbox.get(("resent", k - 1)) is not None
                return self.inbox.get(("measurement", newest)) or resent

            got = self.inbox.wait_for(ready, 1.0)
            if got is True:  # the plant re-sent the step answered: answer it again
                self.inbox.pop(("resent", k - 1))
                self.node.publish(self.node.keys.state, STATE, {**self.sent, "resent": True})
                continue
            if not got:
                if self.inbox.closed or self.ended.is_set():
                    return
                continue
            heartbeat.step(got["t"])
            for j in range(k, newest):  # behind, or a measurement lost (then: predict)
                self.estimate(self.inbox.get(("measurement", j)))
            msg = self.estimate(got)
            if msg["final"]:
                return
            self.inbox.discard_before(newest - 1)
            k = newest + 1

    def estimate(self, m: dict | None) -> dict:
        """One step of the filter on measurement ``m`` (None: predict only, nothing sent)."""
        readings = {} if m is None else {n: m[n] for n in KINDS if n in m}
        if m is not None:
            self.tau = np.asarray(m["tau_cmd"], dtype=float)
        if not self.ekf.started:
            self.ekf.start(readings, INITIAL_STATE)
            e = self.ekf.estimate()
        else:
            e = self.ekf.step(self.tau, readings)
        if m is None:
            return {}
        state = StateMessage(
            seq=m["seq"],
            t=m["t"],
            eta=e.x[:6].tolist(),
            nu=e.x[6:].tolist(),
            final=m["final"],
            d_hat=e.d.tolist(),
            d_rate=e.d_rate.tolist(),
            sigma=e.sigma.tolist(),
            agile_chance=self.ekf.agile_chance,
        )
        self.sent = self.node.send(self.node.keys.state, state)
        return self.sent
