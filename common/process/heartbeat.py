"""The heartbeat of a process's main loop: a hang that the Zenoh lease does not see.

A process whose main loop deadlocks (a lock never released, a wait that never ends) keeps
its Zenoh session, and so its liveliness token, alive: only the loop has stopped. So each
process's loop *beats* (``beat()``, a store of the time: the waits of ``Inbox.wait_for``
beat too, and each step), and a thread of the process's ``Node`` passes the beat on every
``PERIOD_S`` **only while the loop has beaten within ``STALL_S``**: a byte on the pipe its
supervisor gave it (``BEAT_FD_ENV``: local, so a cut network link silences nothing), and
every ``BUS_EVERY``-th time a ``heartbeat`` message on the bus, for the recording and for
anyone watching from elsewhere. The supervisor of the host that runs the process
(launch.py, or ``launch.py join``) takes a ready process whose beat has been missing for
``MISSED_S`` as hung: its loop stopped at most ``STALL_S + PERIOD_S + MISSED_S`` = 2 s
before. A loop that legitimately works longer than ``STALL_S`` without a beat (the
planner's window solve) says so first with ``busy(seconds)``. (Local beats need no network,
and the bus stays quiet: docs/failures.md.)

A process stopped by a signal (SIGSTOP, a debugger: state ``T`` in /proc) is paused, not
hung, for the heartbeat rule; its liveliness token lapses with the lease (10 s) if the
pause lasts, and that rule still applies.

``--freeze ROLE@T`` (a testing aid) blocks the main loop of ROLE for good at its first
step at or after sim time T, in its first attempt only (a restarted process runs on),
while its Zenoh session and its other threads run: the deadlock the heartbeat is for.
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager

#: the heartbeat thread's period, s
PERIOD_S = 0.25
#: a loop silent this long stops the heartbeat (unless it said it is busy), s
STALL_S = 0.75
#: a supervisor takes a ready process whose heartbeat is missing this long as hung, s
MISSED_S = 1.0
#: the environment variable that gives a (re)started process its attempt number
ATTEMPT_ENV = "DMPC_ATTEMPT"
#: the environment variable with the pipe's file descriptor the beats go to
BEAT_FD_ENV = "DMPC_BEAT_FD"
#: one beat in this many also goes on the bus (``heartbeat/<role>``, once a second)
BUS_EVERY = 4

_last = time.monotonic()
_busy_until = 0.0
_freeze: tuple[str, float] | None = None  # (role, sim time) of --freeze, this process's
_role = ""


def beat() -> None:
    """The main loop is alive (cheap: called in every wait and every step)."""
    global _last
    _last = time.monotonic()


def step(t: float) -> None:
    """A beat at the start of the step at sim time ``t``; where ``--freeze`` blocks."""
    beat()
    if _freeze is not None and t >= _freeze[1] - 1e-9:
        _block_for_good(t)


@contextmanager
def busy(seconds: float):
    """``with busy(s):`` the loop may be silent for up to ``s`` seconds (one long solve);
    nested, an inner one ends with the outer one's allowance left."""
    global _busy_until
    beat()
    outer = _busy_until
    _busy_until = max(outer, time.monotonic() + seconds)
    try:
        yield
    finally:
        _busy_until = outer
        beat()


def loop_alive(now: float | None = None) -> bool:
    """Whether the loop beat within ``STALL_S`` (or is busy within what it said)."""
    now = time.monotonic() if now is None else now
    return now - _last <= STALL_S or now < _busy_until


def loop_age_s() -> float:
    """Seconds since the loop's last beat."""
    return time.monotonic() - _last


def attempt() -> int:
    """This process's restart count: 0 in its first attempt (``ATTEMPT_ENV``)."""
    try:
        return int(os.environ.get(ATTEMPT_ENV, "0"))
    except ValueError:
        return 0


def configure(role: str, freeze: tuple[str, float] | None) -> None:
    """This process's role and the run's ``--freeze`` (None: none, or not this role's, or
    a restarted attempt)."""
    global _freeze, _role
    _role = role
    first = attempt() == 0
    _freeze = freeze if (freeze is not None and freeze[0] == role and first) else None


def _beat_fd() -> int | None:
    """The pipe's descriptor from the supervisor (``BEAT_FD_ENV``), non-blocking; None."""
    text = os.environ.get(BEAT_FD_ENV)
    if not text:
        return None
    try:
        fd = int(text)
        os.set_blocking(fd, False)
        return fd
    except (ValueError, OSError):
        return None


def _block_for_good(t: float) -> None:
    from common.process.lifecycle import log

    log(_role, f"testing aid --freeze: main loop blocked for good at t = {t:.2f} s")
    threading.Event().wait()  # never set: the deadlock


def parse_freeze(spec: str | None, roles) -> tuple[str, float] | None:
    """``ROLE@T`` as (role, t); ValueError (one line) on a bad spec."""
    if spec is None:
        return None
    role, sep, t = spec.partition("@")
    try:
        when = float(t)
    except ValueError:
        when = float("nan")
    if not sep or role not in roles or not (when >= 0.0):
        raise ValueError(
            f"invalid --freeze {spec!r}: expected ROLE@T, ROLE one of {', '.join(roles)} "
            "and T a sim time >= 0 s"
        )
    return role, when


class Pulse:
    """The thread that passes the beat on while the loop beats: to the supervisor's pipe
    (if it gave one) every ``PERIOD_S``, and every ``BUS_EVERY``-th time ``send(n)``
    (publishes bus heartbeat number n); started once the process is ready, stopped at
    close."""

    def __init__(self, send, fd: int | None = None):
        self._send = send
        self._fd = fd if fd is not None else _beat_fd()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self.sent = 0
        self.beats = 0

    def start(self) -> Pulse:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(PERIOD_S):
            if not loop_alive():
                continue
            if self._fd is not None:
                try:
                    os.write(self._fd, b".")
                except BlockingIOError:  # the supervisor is behind: it has beats to read
                    pass
                except OSError:  # the supervisor is gone
                    self._fd = None
            if self.beats % BUS_EVERY == 0:
                try:
                    self._send(self.sent)
                    self.sent += 1
                except Exception:  # a closing session: the next beat or the end
                    pass
            self.beats += 1

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2 * PERIOD_S)
