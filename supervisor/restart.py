"""Bounded restarts of the processes of a run that die or hang."""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from pathlib import Path

from common.bus.node import Node
from common.model.params import DT

from .heartbeats import Heartbeats
from .procs import Supervisor

#: a process still running this long after its liveliness token went is hung (a process
#: that ends normally undeclares its token and exits within a fraction of a second), s
HANG_GRACE_S = 3.0
#: the Zenoh lease (``transport/link/tx/lease``, 10 s by default): a host cut off from the
#: run for longer has had its processes' tokens and subscriptions dropped by the router, s
LEASE_S = 10.0


class Restarter:
    """Bounded restarts of the run's restartable processes (the controllers, the
    recorder, the estimator). A process that fails (exits non-zero, or is killed) before
    the plant has finished is restarted with the same command line (the recorder into the
    run's next segment, run-<n>.mcap). A hung one is killed first: its main loop stopped
    (no heartbeat for ``heartbeat.MISSED_S`` while it runs and is not stopped by a signal),
    or its liveliness token is gone while it still runs ``HANG_GRACE_S`` later (its Zenoh
    lease expired: the whole process stopped). A clean exit (code 0) is not restarted; a
    hung process that cannot be restarted (the plant, the planner) fails the run, and so
    does a restarted one not ready within ``ready_timeout``. Each restart is an ``event``
    (kind ``restart``) on the bus, published once the new process is ready for the
    recorder, so that the recording says so."""

    def __init__(
        self,
        sup: Supervisor,
        node: Node,
        limit: int,
        out: Path,
        ready_timeout: float = 180.0,
        reachable=None,
        last_contact=None,
    ):
        """``reachable()``: whether this host reaches the run now (a joined host: it sees
        the plant's token and hears the run); while it does not, nobody is judged (a cut
        link silences every heartbeat and token), and after a cut longer than ``LEASE_S``
        (from ``last_contact()``, the monotonic time the run was last heard, else from
        when the cut was seen) every process is restarted, as the run has seen them die."""
        self.sup, self.node, self.limit, self.out = sup, node, limit, out
        self.reachable = reachable or (lambda: True)
        self.last_contact = last_contact or time.monotonic
        self.cut_since: float | None = None
        self.was_reachable = False
        self.ready_timeout = ready_timeout
        self.heartbeats = Heartbeats(node, sup.beats)
        self.count: dict[str, int] = {}
        self.ready: set[str] = set()  # roles seen alive since their last (re)start
        self.ready_at: dict[str, float] = {}  # role -> when it was seen ready (monotonic)
        self.pending: dict[str, dict] = {}  # role -> restart event waiting for it to be ready
        self.missing_since: dict[str, float] = {}  # role -> when its token went while it runs
        # restarted roles whose token has not been seen absent since: the token there may
        # still be the dead process's, on its way out, not the new one's
        self.old_token: set[str] = set()
        self.seq = 0  # the newest step seen on the bus (for the events' seq and t)

    def check(self, restart: bool = True) -> str | None:
        """One pass (``restart`` False: only publish the pending events); returns an error
        text when a process is beyond its restarts."""
        if not self.reachable():
            if self.was_reachable and self.cut_since is None:
                self.cut_since = self.last_contact()
                print(f"[{self.node.role}] the run is out of reach (its link?)", file=sys.stderr)
            return None
        self.was_reachable = True
        if self.cut_since is not None:
            return self.back_in_reach(time.monotonic() - self.cut_since)
        alive = self.node.alive()
        for role in self.sup.procs:
            if role not in alive:
                self.old_token.discard(role)
            elif role not in self.old_token:  # the token is this process's, not a dead one's
                if role not in self.ready:
                    self.ready_at[role] = time.monotonic()
                self.ready.add(role)
        for role, proc in list(self.sup.procs.items()):
            if not restart:
                continue
            if not proc.spec.restartable:
                stuck = self.loop_hung(role, proc)
                if stuck:
                    self.sup.kill(role)
                    return f"{role} {stuck}; it cannot be restarted"
                continue
            late = self.not_ready(role)
            if late:
                return late
            reason = self.failure(role, proc, alive)
            if reason is None:
                continue
            n = self.count.get(role, 0) + 1
            if n > self.limit:
                used = f"--restarts {self.limit} used up ({self.sup.tail(role)})"
                return f"{role} {reason}; not restarted again: {used}"
            self.restart(role, proc.spec, n, reason)
        self.announce_ready()
        return None

    def failure(self, role: str, proc, alive: set) -> str | None:
        """Why ``role`` needs a restart (a hung one is killed first), or None: running and
        alive, or ended cleanly (code 0: it saw the run's end, or was told to stop)."""
        code = proc.popen.poll()
        stuck = self.loop_hung(role, proc)
        if stuck:
            self.sup.kill(role)
            return stuck
        gone = code is None and role in self.ready and role not in alive
        if not gone:
            self.missing_since.pop(role, None)
        elif (
            time.monotonic() - self.missing_since.setdefault(role, time.monotonic()) > HANG_GRACE_S
        ):
            self.sup.kill(role)
            return "hung (its liveliness token expired)"
        if code is None or code == 0:
            return None
        if code < 0 and -code in signal.valid_signals():
            return f"killed by {signal.Signals(-code).name}"
        return f"exited with code {code}"

    def back_in_reach(self, cut: float) -> str | None:
        """The run is in reach again after ``cut`` seconds: every process's clocks start
        over; past the lease, each is restarted (the run saw it go)."""
        self.cut_since = None
        now = time.monotonic()
        for role in self.sup.procs:
            self.ready_at[role] = now
            self.missing_since.pop(role, None)
        if cut <= LEASE_S:
            return None
        reason = f"cut off from the run for {cut:.0f} s (past the {LEASE_S:g} s lease)"
        for role, proc in list(self.sup.procs.items()):
            if not proc.spec.restartable or proc.popen.poll() is not None:
                continue
            n = self.count.get(role, 0) + 1
            if n > self.limit:
                return f"{role} {reason}; not restarted again: --restarts {self.limit} used up"
            self.sup.kill(role)
            self.restart(role, proc.spec, n, reason)
        return None

    def loop_hung(self, role: str, proc) -> str | None:
        """Why a running, ready process's main loop is taken as hung (no heartbeat), or None."""
        if proc.popen.poll() is not None or role not in self.ready:
            return None
        was_starving = role in self.heartbeats.starving
        silent = self.heartbeats.hung(role, proc.popen.pid, self.ready_at[role])
        if silent is None:
            if role in self.heartbeats.starving and not was_starving:  # once a silence
                text = f"{role} silent, waiting for a CPU: starved, not hung (not restarted)"
                self.node.event("starved", text, "warning", self.seq, self.seq * DT)
            return None
        return f"hung (its main loop stopped: no heartbeat for {silent:.1f} s)"

    def not_ready(self, role: str) -> str | None:
        """The one-line failure of a restarted process not ready within the timeout."""
        d = self.pending.get(role)
        if d is None or role in self.ready:
            return None
        waited = (time.time_ns() - d["wall_ns"]) / 1e9
        if waited <= self.ready_timeout:
            return None
        return (
            f"{role}, restarted at step {d['step']} ({d['reason']}), was not ready within "
            f"{self.ready_timeout:g} s: {self.sup.tail(role) or 'no output'}"
        )

    def restart(self, role: str, spec, n: int, reason: str) -> None:
        """Start attempt ``n`` of ``role`` (the recorder into the run's next segment: the
        killed one keeps its flushed chunks); its event waits until it is ready."""
        self.count[role] = n
        if role == "recorder":
            argv = list(spec.argv)
            argv[argv.index("--out") + 1] = str(self.out / f"run-{n + 1}.mcap")
            spec = dataclasses.replace(spec, argv=argv)
        self.ready.discard(role)
        self.old_token.add(role)
        self.missing_since.pop(role, None)
        self.sup.start(spec, attempt=n)
        with self.sup.lock:
            text = f"{role} {reason} at step {self.seq}: restarted ({n} of {self.limit})"
            print(f"[{self.node.role}] {text}", file=sys.stderr, flush=True)
        # (a lockstep plant waits for a restarting controller as long as its start may take)
        data = {"role": role, "attempt": n, "ready_timeout": self.ready_timeout}
        self.node.event("restarting", text, "info", self.seq, self.seq * DT, data=data)
        self.pending[role] = {
            "role": role,
            "attempt": n,
            "limit": self.limit,
            "reason": reason,
            "step": self.seq,
            "wall_ns": time.time_ns(),
        }

    def announce_ready(self) -> None:
        """The restart events of the restarted processes that are ready (once the recorder
        is, so that the recording holds them)."""
        # (a joined host has no recorder of its own: the run's records its events)
        recording = "recorder" in self.ready or "recorder" not in self.sup.procs
        for role in [r for r in self.pending if r in self.ready and recording]:
            d = self.pending.pop(role)
            back = (time.time_ns() - d["wall_ns"]) / 1e9
            text = (
                f"{role} {d['reason']} at step {d['step']}; restarted ({d['attempt']} of "
                f"{d['limit']}), back after {back:.1f} s"
            )
            self.node.event(
                "restart", text, "warning", self.seq, self.seq * DT, data=d, stderr=False
            )

    def flush_events(self, timeout: float = 5.0) -> None:
        """Before the run ends: wait (bounded) for restarted processes to be ready, so that
        their restart events reach the recording."""
        deadline = time.monotonic() + timeout
        while self.pending and time.monotonic() < deadline:
            self.check(restart=False)
            time.sleep(0.05)
