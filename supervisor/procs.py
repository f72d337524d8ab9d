"""The processes of a run: started in their scheduling tier, their output logged, stopped
in order (SIGINT, then SIGTERM, then SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.process import heartbeat, priority

HERE = Path(__file__).resolve().parents[1]


@dataclass
class ProcSpec:
    role: str
    argv: list
    critical: bool = True  #: its failure ends the run (unless it can be restarted)
    restartable: bool = False  #: launch.py restarts it when it dies or hangs (bounded)
    #: its scheduling tier once ready (common.process.priority); it warms up below
    tier: str = "control"


@dataclass
class Proc:
    spec: ProcSpec
    popen: subprocess.Popen
    lines: list = field(default_factory=list)
    beat_fd: int | None = None  #: the read end of its heartbeat pipe
    pump: threading.Thread | None = None  #: the thread that logs its output
    #: a beat of its has come: its main loop runs, so it handles SIGINT (``stop``)
    beaten: bool = False


class StartError(RuntimeError):
    """A process could not be started (its one-line reason names it)."""


class Supervisor:
    """Starts, watches and stops the processes of one run."""

    def __init__(self, out_dir: Path, tiers: priority.Tiers):
        self.procs: dict[str, Proc] = {}
        self.out_dir = out_dir
        self.tiers = tiers
        self.lock = threading.Lock()
        #: role -> when its main loop's last beat came on its pipe (monotonic)
        self.beats: dict[str, float] = {}
        self._beat_reader: threading.Thread | None = None

    def start(self, spec: ProcSpec, attempt: int = 0) -> None:
        """Start (attempt 0) or restart (attempt n: its log is appended to) a process: a
        control-tier process in the warm-up tier, told to take the control tier as it
        declares itself ready; the recorder in its own tier. StartError (one line) when it
        cannot be started; nothing of it is left running then."""
        try:
            self._start(spec, attempt)
        except OSError as exc:
            what = "restarted" if attempt else "started"
            raise StartError(
                f"{spec.role} could not be {what}: {exc.strerror or exc}"
                + (f" ({exc.filename})" if exc.filename else "")
            ) from None

    def _start(self, spec: ProcSpec, attempt: int) -> None:
        env = dict(os.environ, DMPC_SUPERVISED="1", PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = str(HERE) + os.pathsep + env.get("PYTHONPATH", "")
        env.pop(priority.READY_ENV, None)
        env[heartbeat.ATTEMPT_ENV] = str(attempt)
        beat_r, beat_w = os.pipe()  # its main loop's beats (common.process.heartbeat)
        env[heartbeat.BEAT_FD_ENV] = str(beat_w)
        tiers = self.tiers
        warm = spec.tier == "control" and tiers.enabled and tiers.permitted
        if warm:
            env[priority.READY_ENV] = tiers.control.encode()
        try:
            log = open(self.out_dir / "logs" / f"{spec.role}.log", "a" if attempt else "w")
            if attempt:
                log.write(f"--- launch.py: restart {attempt} ---\n")
            try:
                p = subprocess.Popen(
                    spec.argv,
                    cwd=os.getcwd(),  # the user's: relative paths in its flags mean what they say
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    text=True,
                    bufsize=1,
                    pass_fds=(beat_w,),
                )
            except BaseException:
                log.close()
                raise
        except BaseException:
            os.close(beat_r)
            raise
        finally:
            os.close(beat_w)
        os.set_blocking(beat_r, False)
        if tiers.enabled:  # before it has started a thread of its own: they inherit it
            try:
                priority.apply(p.pid, tiers.warmup if warm else getattr(tiers, spec.tier))
            except OSError:  # not left running outside the supervisor's reach
                self._abandon(p, beat_r, log)
                raise
            tiers.roles[spec.role] = "warmup, then control" if warm else spec.tier
        proc = Proc(spec, p, beat_fd=beat_r)
        old = self.procs.get(spec.role)
        self.procs[spec.role] = proc
        if old is not None and old.beat_fd is not None:
            self._close_beats(old)
        proc.pump = threading.Thread(target=self._pump, args=(proc, log), daemon=True)
        proc.pump.start()
        if self._beat_reader is None:
            self._beat_reader = threading.Thread(target=self._read_beats, daemon=True)
            self._beat_reader.start()

    @staticmethod
    def _abandon(p: subprocess.Popen, beat_r: int, log) -> None:
        """Kill and reap a process just started that cannot be supervised."""
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()
        p.stdout.close()
        os.close(beat_r)
        log.close()

    def _read_beats(self) -> None:
        """Every 0.1 s, the beats waiting on each process's pipe (a few bytes)."""
        while True:
            for role, proc in list(self.procs.items()):
                fd = proc.beat_fd
                if fd is None:
                    continue
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if data:
                    self.beats[role] = time.monotonic()
                    proc.beaten = True
                elif proc.popen.poll() is not None:  # it has exited: no more beats
                    self._close_beats(proc)
            time.sleep(0.1)

    @staticmethod
    def _close_beats(proc: Proc) -> None:
        fd, proc.beat_fd = proc.beat_fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass

    def _pump(self, proc: Proc, log) -> None:
        with log:
            for line in proc.popen.stdout:
                log.write(line)
                log.flush()
                line = line.rstrip("\n")
                proc.lines.append(line)
                del proc.lines[:-50]
                text = line if line.startswith("[") else f"[{proc.spec.role}] {line}"
                with self.lock:
                    print(
                        "\r\033[K" + text if sys.stderr.isatty() else text,
                        file=sys.stderr,
                        flush=True,
                    )

    def failed(self) -> list[tuple[str, int]]:
        """Critical processes that have exited (role, code)."""
        return [
            (r, p.popen.returncode)
            for r, p in self.procs.items()
            if p.popen.poll() is not None and p.spec.critical
        ]

    def started(self, role: str) -> bool:
        return role in self.procs

    def wait(self, role: str, timeout: float) -> int | None:
        """``role``'s exit code once it has exited, waiting up to ``timeout`` s; None while
        it runs, and for a role never started (after ``timeout``, so that a loop on it does
        not spin: ``started`` tells the two apart)."""
        proc = self.procs.get(role)
        if proc is None:
            time.sleep(max(0.0, timeout))
            return None
        try:
            return proc.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, roles=None, grace: float = 3.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``grace`` seconds. A process
        that has not beaten yet gets SIGTERM first: it may still be importing, before it
        handles SIGINT, and Python would end it in a KeyboardInterrupt traceback (in the
        run's log); SIGTERM ends it silently then, and stops it as SIGINT does once it
        handles both (``common.process.lifecycle.Stop``)."""
        procs = [self.procs[r] for r in (roles or list(self.procs)) if r in self.procs]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [p for p in procs if p.popen.poll() is None]
            if not alive:
                return
            for p in alive:
                first = sig == signal.SIGINT and not p.beaten
                try:
                    os.killpg(p.popen.pid, signal.SIGTERM if first else sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            for p in alive:
                try:
                    p.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def kill(self, role: str) -> None:
        """SIGKILL a process group at once (a hung process) and reap it (none: nothing)."""
        if role not in self.procs:
            return
        p = self.procs[role].popen
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            pass

    def tail(self, role: str, n: int = 3) -> str:
        """The last ``n`` non-blank lines of ``role``'s output, in one line ("" for a role
        never started); of an exited process, once its last line is read (bounded)."""
        proc = self.procs.get(role)
        if proc is None:
            return ""
        if proc.pump is not None and proc.popen.poll() is not None:
            proc.pump.join(1.0)
        lines = [s for s in proc.lines if s.strip()]
        return " | ".join(lines[-n:])
