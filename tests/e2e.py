"""Helpers of the end-to-end tests: run launch.py as a real process, find its children,
read its recording back. Not a test module."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from common.bus.transport import free_port

ROOT = Path(__file__).resolve().parents[1]
#: the largest error from 5 s on that a default helix run may have, m: once on the path (it
#: joins at 3.4 s) the default run's is 0.022 cm at most (lockstep, 2026-12-21), and the
#: realtime runs beside a CPU hog measured no more (their faults and floods included); 2.8x
#: that
ONCE_ON_PATH_MAX_M = 0.0006


def wait_for(pred, timeout: float, every: float = 0.05):
    """Poll ``pred`` until it is truthy (returned) or ``timeout`` s pass (then its last,
    falsy, value)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(every)
    return pred()


def launch_cmd(out: Path, port: int, *args) -> list:
    """launch.py's command line listening on ``port``: over TLS for a ``--secure`` run, on
    every address for one with ``--remote`` roles (other namespaces reach it)."""
    proto = "tls" if "--secure" in args else "tcp"
    host = "0.0.0.0" if "--remote" in args else "127.0.0.1"
    return [
        sys.executable,
        str(ROOT / "launch.py"),
        "--out",
        str(out),
        "--listen",
        f"{proto}/{host}:{port}",
        "--quiet",
        *args,
    ]


def run_launch(out: Path, *args, timeout: float = 400) -> tuple[subprocess.CompletedProcess, int]:
    port = free_port()
    proc = subprocess.run(
        launch_cmd(out, port, *args), cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    return proc, port


def command_lines() -> dict[int, str]:
    """pid -> full command line of every live (non-zombie) process, from /proc (ps would
    cut long lines to the terminal's width)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if (d / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue
            args = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError):
            continue
        out[int(d.name)] = " ".join(a.decode(errors="replace") for a in args if a)
    return out


def processes_of_run(port: int, ignore: str | None = None) -> list[str]:
    """Command lines of live processes that belong to the run on ``port`` (launch.py
    listens on it and all its children connect to tcp/ or tls/127.0.0.1:<port>), but those
    whose command line holds ``ignore``."""
    needle = f"127.0.0.1:{port}"
    return [
        f"{pid} {cmd}"
        for pid, cmd in command_lines().items()
        if needle in cmd and not (ignore and ignore in cmd)
    ]


def wait_no_processes(port: int, timeout: float = 10.0, ignore: str | None = None) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        left = processes_of_run(port, ignore)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.1)


def load_summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def agent_pid(port: int, name: str) -> int | None:
    """The pid of agent ``name`` of the run on ``port``, if it is running."""
    for pid, cmd in command_lines().items():
        if f"tcp/127.0.0.1:{port}" in cmd and f" -m agents {name} " in cmd:
            return pid
    return None


def first_copies(entries):
    """The entries without the copies marked ``resent`` (a lockstep plant re-sends a step's
    state when it has waited long for its plans, an agent its plan in answer: a copy with
    its own stamp); each copy is checked to be its first but for the stamp."""
    first, out = {}, []
    for e in entries:
        d = e.data
        slot = (d["seq"], d.get("round"), d.get("controller"))
        if d.get("resent"):
            strip = {k: v for k, v in d.items() if k not in ("stamp_ns", "resent")}
            assert strip == {k: v for k, v in first[slot].data.items() if k != "stamp_ns"}
            continue
        first[slot] = e
        out.append(e)
    return out


def path_errors(out: Path):
    """(t, |p - p_ref|) of a run's recorded ground truth (the first copy of each step), in
    step order: for bounds on a named part of the run (e.g. from 5 s, once on the path)."""
    import numpy as np

    from common.recording.mcap_io import read_messages

    truth = {}
    for m in read_messages(str(out / "run.mcap"), valid_only=True):
        if m.topic.endswith("/truth"):
            truth.setdefault(m.data["seq"], m.data)
    rows = [truth[k] for k in sorted(truth)]
    t = np.array([d["t"] for d in rows])
    e = np.array([np.linalg.norm(np.subtract(d["eta"][:3], d["eta_ref"][:3])) for d in rows])
    return t, e


def missed_deadlines(out: Path) -> str:
    """Where a realtime run's plans came after the deadline, for a failing assertion to
    say: each step's controllers, its state-to-plans latency, and the plant's clock slips."""
    from common.recording.mcap_io import read_messages

    lines, slips = [], []
    for m in read_messages(str(out / "run.mcap"), valid_only=True):
        d = m.data
        if m.topic.endswith("/thrust") and d.get("deadline_miss"):
            late = (d["plans_in_ns"] - d["state_stamp_ns"]) / 1e6
            lines.append(f"step {d['seq']}: {','.join(sorted(d['deadline_miss']))} ({late:.0f} ms)")
        elif "/event/" in m.topic and d.get("kind") == "clock_slip":
            slips.append(f"step {d.get('seq')}: {d.get('text')}")
    return "; ".join(lines[:40] + slips[:10]) or "no step missed its deadline"
