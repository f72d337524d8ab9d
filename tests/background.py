"""launch.py runs driven in background threads, so that the suite's wall-clock-bound
realtime runs go side by side instead of one after the other. Not a test module.

A test module declares a run with ``scenario(name, args, drive, users)``; the session
fixture ``background`` (conftest.py) starts, at its first use, every declared run that a
selected test uses, all at once. A test then ``background[name].result()``: it waits for
that run and gets it back (its exit code, directories, what ``drive`` stored), or the
driver's exception. Every process a run started is stopped by its thread, also on failure.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
import traceback
from pathlib import Path

from e2e import ROOT, launch_cmd, wait_for, wait_no_processes

from common.bus.transport import free_port

#: name -> {"args", "drive", "users"}, filled by the test modules at import
REGISTRY: dict[str, dict] = {}


def scenario(name: str, args: list, drive=None, users: tuple = (), exclusive: bool = False) -> None:
    """Declare a background run: launch.py ``args``; ``drive(run)`` acts on it while it
    goes (the run is started and ready); ``users``: the test functions that check it;
    ``exclusive``: it loads the machine by design (a flood, a fuzzer), so it runs with no
    other background run beside it, whose deadlines it would take."""
    REGISTRY[name] = {
        "args": list(args),
        "drive": drive,
        "users": tuple(users),
        "exclusive": exclusive,
    }


class BackgroundRun(threading.Thread):
    def __init__(self, name: str, tmp: Path, args: list, drive=None, timeout: float = 400.0):
        super().__init__(name=f"run-{name}", daemon=True)
        self.tmp, self.args, self.drive, self.timeout = tmp, args, drive, timeout
        self.out = tmp / "run"
        self.port = free_port()
        self.err_path = tmp / "launch.err"
        self.popen: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.left: list = []  #: processes of the run still alive after it (should be none)
        self.data: dict = {}  #: what the driver stored
        self.error: str | None = None
        self.t_ready: float | None = None
        self.on_end = None  #: called when the run is over (frees its slot, conftest.py)
        self.launched = threading.Event()  #: set once the thread has been started

    def ready(self, timeout: float = 240.0) -> bool:
        """Wait until launch.py says every process is ready (for drivers)."""
        ok = wait_for(
            lambda: "processes ready" in self.err_path.read_text() or self.popen.poll() is not None,
            timeout,
        )
        ok = ok and self.popen.poll() is None
        if ok and self.t_ready is None:
            self.t_ready = time.monotonic()
        return ok

    def run(self) -> None:
        with open(self.err_path, "w") as err:
            try:
                self.popen = subprocess.Popen(
                    launch_cmd(self.out, self.port, *self.args),
                    cwd=ROOT,
                    stdout=subprocess.DEVNULL,
                    stderr=err,
                    text=True,
                    start_new_session=True,
                )
                if self.drive is not None:
                    self.drive(self)
                self.popen.wait(self.timeout)
            except BaseException:  # noqa: BLE001 - handed to the test by result()
                self.error = traceback.format_exc()
            finally:
                self._stop_launch()
        self.returncode = self.popen.returncode if self.popen is not None else None
        self.left = wait_no_processes(self.port)
        if self.on_end is not None:
            self.on_end()

    def start(self) -> None:
        super().start()
        self.launched.set()

    def _stop_launch(self) -> None:
        p = self.popen
        if p is None or p.poll() is not None:
            return
        os.killpg(p.pid, signal.SIGINT)  # launch.py stops what it started
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()

    def result(self) -> BackgroundRun:
        if not self.launched.wait(4 * (self.timeout + 60)):
            raise AssertionError(f"{self.name} was never started")
        self.join(self.timeout + 60)
        if self.is_alive():
            raise AssertionError(f"{self.name} did not end")
        if self.error:
            raise AssertionError(f"{self.name}: its driver failed:\n{self.error}")
        return self

    def stderr(self) -> str:
        return self.err_path.read_text() if self.err_path.exists() else ""
