"""The one lifecycle of every process of a run: parse, configure, open, ready, stop, close.

Each process's ``__main__`` is ``run_entry_point(prog, parser, configure, run)``: parse
the command line, build its configuration (``configure``: bad input is a one-line error,
exit code 2), then ``run(config)``. Inside ``run``, ``node_process`` opens the Zenoh
session and the process's ``Node`` and turns SIGINT and SIGTERM into a ``Stop`` that the
process's loop sees; on the way out the node and the session are closed, whatever happened.
Every line a process writes for people is ``log(role, text)``: ``[role] text``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass

from common.bus.transport import add_zenoh_args, config_from_args, open_session


def log(role: str, text: str) -> None:
    """One line for people on stderr, ``[role] text`` (launch.py shows it as it is)."""
    print(f"[{role}] {text}", file=sys.stderr, flush=True)


class Stop:
    """Set by SIGINT or SIGTERM (or by the process itself): the process then ends its loop
    and closes cleanly. ``on_stop`` callbacks run when it is set (e.g. to wake a wait).

    Its signal handler (``handling``) takes no lock. Python runs a handler in the main
    thread between two bytecodes, possibly while that thread holds the very lock that
    setting an ``Event`` takes (inside an earlier handler's ``set``, or in a wait's
    bookkeeping): the handler then waits for itself for ever. Two SIGTERMs a moment apart
    hung launch.py so, with every child already gone. The handler only marks the stop and
    writes a byte to a pipe; a thread of its own sets the event and runs the callbacks."""

    def __init__(self):
        self.event = threading.Event()
        self.signal_name: str | None = None
        self._callbacks = []
        self._signalled = False  #: a handler ran (seen at once, before the event is set)
        self._wake: int | None = None  #: the pipe's write end while signals are handled

    def __bool__(self) -> bool:
        return self._signalled or self.event.is_set()

    def on_stop(self, callback) -> None:
        self._callbacks.append(callback)

    def set(self, signum=None, frame=None) -> None:
        """Set it (from code, not from a signal handler: ``handling`` installs the safe
        one)."""
        if signum is not None and self.signal_name is None:
            self.signal_name = signal.Signals(signum).name
        self.event.set()
        for cb in self._callbacks:
            cb()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)

    def _on_signal(self, signum, frame) -> None:
        if self.signal_name is None:
            self.signal_name = signal.Signals(signum).name
        self._signalled = True
        wake = self._wake
        if wake is not None:
            try:
                os.write(wake, b"\0")
            except OSError:  # the pipe is full (the watcher is woken already) or closed
                pass

    def _watch(self, read_end: int) -> None:
        try:
            while os.read(read_end, 64):
                if not self.event.is_set():
                    self.set()
        finally:
            os.close(read_end)

    @contextmanager
    def handling(self, signals=(signal.SIGINT, signal.SIGTERM)):
        """``with stop.handling():`` the signals set this Stop (safely: see the class);
        their former handlers are back on the way out."""
        read_end, write_end = os.pipe()
        os.set_blocking(write_end, False)
        self._wake = write_end
        watcher = threading.Thread(
            target=self._watch, args=(read_end,), name="stop-signals", daemon=True
        )
        watcher.start()
        old = {s: signal.signal(s, self._on_signal) for s in signals}
        try:
            yield self
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._wake = None
            os.close(write_end)  # the watcher reads the end of the pipe and ends
            watcher.join(1.0)


@dataclass(frozen=True)
class ProcessConfig:
    """What a process started by launch.py runs with: its role, the run's settings
    (``common.config.RunConfig``), its Zenoh configuration and its own flags."""

    role: str
    run: object  #: common.config.RunConfig
    zenoh: object  #: zenoh.Config
    args: argparse.Namespace


def process_parser(prog: str, description: str, roles) -> argparse.ArgumentParser:
    """The parser of a process: its role, the run's settings, the Zenoh flags."""
    from common.config import RUN, add_arguments
    from common.process.cli import Parser

    ap = Parser(prog=prog, description=description)
    ap.add_argument("role", choices=tuple(roles), help="the process's role (ps shows it)")
    add_arguments(ap, scopes=(RUN,))
    add_zenoh_args(ap)
    return ap


def process_config(args: argparse.Namespace) -> ProcessConfig:
    """The ProcessConfig of parsed flags; ValueError (one line) on a bad combination."""
    from common.config import RUN, from_args
    from common.process import heartbeat
    from common.security.tls import Secure

    run = from_args(args, scopes=(RUN,)).validate()
    heartbeat.configure(args.role, run.freeze_plan())
    secure = Secure(run.secure, args.role, run.robot) if run.secure else None
    return ProcessConfig(args.role, run, config_from_args(args, secure), args)


@contextmanager
def node_process(role: str, robot: str, zenoh_config, faults=None, clock: str = "lockstep"):
    """``with node_process(...) as (node, stop)``: the session and the Node of a process
    of a run on ``clock`` (which sets how its publications meet congestion), SIGINT/SIGTERM
    turned into ``stop``; both closed on the way out."""
    from common.bus.node import Node, congestion_for

    die_with_parent()
    stop = Stop()
    try:
        with stop.handling(), open_session(zenoh_config) as session:
            node = Node(session, robot, role, faults, congestion_for(clock))
            try:
                yield node, stop
            finally:
                node.close()
    finally:
        if os.environ.get("DMPC_SUPERVISED") == "1":
            # on its way out: a supervisor's SIGINT now would only turn the interpreter's
            # shutdown into a KeyboardInterrupt traceback; SIGTERM ends it at once
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_entry_point(prog: str, parser, run, configure=lambda args: args, argv=None) -> None:
    """Parse (``argv``, else the command line), configure, run; bad input (ValueError) is
    one line and exit code 2, Ctrl-C before the process has its own handler is 130."""
    args = parser.parse_args(argv)
    name = getattr(args, "role", None) or prog
    try:
        sys.exit(run(configure(args)))
    except ValueError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def native_stdout_to_stderr() -> None:
    """Zenoh's log (Rust) writes to file descriptor 1: make that stderr, where the
    process's log is, and keep Python's ``sys.stdout`` (a summary) on the original."""
    sys.stdout.flush()
    original = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = os.fdopen(original, "w", buffering=1)


def die_with_parent() -> None:
    """When started by launch.py (DMPC_SUPERVISED=1), ask Linux to SIGTERM this process if
    launch.py dies, so that not even a SIGKILL of the supervisor leaves orphans."""
    if os.environ.get("DMPC_SUPERVISED") != "1" or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)
    except OSError:
        pass
