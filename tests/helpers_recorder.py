"""Shared pieces of the recorder tests: a Zenoh router session on a free loopback port, the
recorder as a real subprocess, valid messages of every type, bounded waits.

Not a test module (pytest collects ``test_*.py`` only); imported by the recorder tests.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from common.bus.keys import Keys
from common.bus.messages import EVENT, PATH, PLAN, STATE, THRUST
from common.bus.transport import free_port, make_config

ROOT = Path(__file__).resolve().parents[1]
WAIT_S = 30.0  #: upper bound of every wait on another process


@contextlib.contextmanager
def router_session(port: int):
    """A Zenoh session in router mode listening on tcp/127.0.0.1:port (no multicast)."""
    conf = make_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router")
    with zenoh.open(conf) as session:
        yield session


class AliveWatch:
    """Liveliness of ``dmpc/<robot>/alive/<role>``: ``wait_alive`` / ``wait_gone``."""

    def __init__(self, session, key: str):
        self._cv = threading.Condition()
        self.alive = False
        self._sub = session.liveliness().declare_subscriber(key, self._on, history=True)

    def _on(self, sample) -> None:
        with self._cv:
            self.alive = sample.kind == zenoh.SampleKind.PUT
            self._cv.notify_all()

    def wait_alive(self, timeout: float = WAIT_S) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self.alive, timeout)

    def undeclare(self) -> None:
        self._sub.undeclare()


@contextlib.contextmanager
def recorder_process(port: int, out: Path, robot: str = "rov0", extra=()):
    """``python -m recorder recorder ...`` connected to the router; killed on exit."""
    cmd = [
        sys.executable,
        "-m",
        "recorder",
        "recorder",
        "--robot",
        robot,
        "--out",
        str(out),
        "--connect",
        f"tcp/127.0.0.1:{port}",
        *extra,
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=WAIT_S)


@contextlib.contextmanager
def recording_session(tmp_path: Path, robot: str = "rov0", extra=(), before=None):
    """A router session, a recorder connected to it and alive: yields (session, proc, out).
    ``before(session)``, if given, runs on the session before the recorder starts (e.g. the
    liveliness token of another role, there from the recorder's start as in a run)."""
    port = free_port()
    out = tmp_path / "run.mcap"
    with router_session(port) as session:
        if before is not None:
            before(session)
        watch = AliveWatch(session, Keys(robot).alive("recorder"))
        with recorder_process(port, out, robot, extra) as proc:
            if not watch.wait_alive(WAIT_S):
                proc.kill()
                _, err = proc.communicate(timeout=WAIT_S)
                raise AssertionError(
                    f"recorder not alive within {WAIT_S} s (exit {proc.returncode}): {err[-2000:]}"
                )
            try:
                yield session, proc, out
            finally:
                watch.undeclare()


def wait_until(predicate, timeout: float = WAIT_S, poll_s: float = 0.05):
    """Poll ``predicate`` until it is truthy (returned) or ``timeout`` s pass (None)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value or None
        time.sleep(poll_s)


# -- messages ---------------------------------------------------------------------------
def state_payload(k: int, dt: float = 0.1) -> bytes:
    """A valid state at step k: moving north, diving, turning (NED, m, rad)."""
    eta = [0.1 * k, 0.05 * k, 1.0 + 0.02 * k, 0.0, 0.0, 0.05 * k]
    return STATE.encode(
        {
            "seq": k,
            "t": k * dt,
            "eta": eta,
            "nu": [0.1] * 6,
            "eta_ref": eta,
            "nu_ref": [0.1] * 6,
            "final": False,
        }
    )


def plan_payload(k: int, controller: str = "surge", horizon: int = 3) -> bytes:
    return PLAN.encode(
        {
            "seq": k,
            "t": 0.1 * k,
            "controller": controller,
            "round": 0,
            "final": True,
            "u": [1.0] * horizon,
            "x_pred": [[0.0] * 12 for _ in range(horizon + 1)],
            "solve_ms": 1.5,
            "status": "ok",
            "iterations": 3,
            "peer_seq": {"heave": k - 1},
            "stale": False,
        }
    )


def thrust_payload(k: int) -> bytes:
    return THRUST.encode(
        {
            "seq": k,
            "t": 0.1 * k,
            "u_cmd": [0.0] * 5,
            "thrusts": [0.0] * 5,
            "tau": [0.0] * 6,
            "disturbance": [0.0] * 6,
            "saturated": False,
            "state_stamp_ns": time.time_ns(),
            "plans_in_ns": time.time_ns(),
            "deadline_miss": {},
        }
    )


def path_payload(n: int = 20) -> bytes:
    pts = [[0.1 * i, 0.05 * i, 1.0 + 0.02 * i] for i in range(n)]
    return PATH.encode({"seq": 0, "t": 0.0, "points": pts, "target_points": pts, "dt": 0.1})


def event_payload(kind: str, source: str = "plant", seq: int = 0) -> bytes:
    return EVENT.encode(
        {
            "seq": seq,
            "t": 0.0,
            "source": source,
            "level": "info",
            "kind": kind,
            "text": f"{source} {kind}",
        }
    )
