"""Recording durability, with real processes over Zenoh on loopback.

* After a SIGKILL of the recorder mid-run, the file it was writing gives back every
  message up to its last flush (a contiguous prefix of the run's states), and
  ``launch.py report`` reads it; the supervisor restarts the recorder into the run's next
  segment (``run-2.mcap``) and the summary lists both segments.
* Ctrl-C on ``launch.py`` (SIGINT to the process alone, or to its process group as a
  terminal sends it), in both clocks: every process of the run is gone within 5 s, the
  MCAP is finished, summary.json says the run was interrupted and how many steps ran, and
  the exit code is 130.

Plus the pieces without processes: ``run_segments``/``read_run`` and the recorder's flush
rule. Every test stops everything it started, also when it fails."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e import (
    ROOT,
    command_lines,
    first_copies,
    free_port,
    launch_cmd,
    load_summary,
    processes_of_run,
    wait_for,
)
from helpers_recorder import event_payload, state_payload

from common.bus.keys import Keys
from common.recording.mcap_io import McapRecorderWriter, read_recording, read_run, run_segments
from recorder.core import FLUSH_INTERVAL_S, Recorder

STATE_KEY = "dmpc/rov0/state"
STOP_WITHIN_S = 5.0  #: the issue's bound on Ctrl-C -> every process gone
#: how far behind the recorder may be on top of its flush interval: its queue and the hops
#: (it runs at nice 10 on a busy 2-core machine); messages older than FLUSH_INTERVAL_S +
#: this at the kill must be in the killed file
RECORDER_LAG_ALLOWANCE_S = 1.0


# -- segments, without processes ----------------------------------------------------------
def write_segment(path: Path, seqs, finish: bool, robot: str = "rov0") -> None:
    """A segment holding the states ``seqs``: finished, or flushed and left as a killed
    writer leaves it (no summary, no footer)."""
    w = McapRecorderWriter(str(path), metadata={"robot": robot, "segment": path.name})
    for k in seqs:
        w.write(STATE_KEY, state_payload(k), 1_000 + k, 1_000 + k, "dmpc.state")
    w.flush()
    if finish:
        w.finish()
    else:
        data = path.read_bytes()  # everything flushed, as the kernel has it at a SIGKILL
        w.finish()
        path.write_bytes(data)


def test_run_segments_in_numeric_order(tmp_path):
    for name in (
        "run-10.mcap",
        "run.mcap",
        "run-3.mcap",
        "run-2.mcap",
        "run-x.mcap",
        "run-0.mcap",
        "run-02.mcap",
        "other.mcap",
        "run-2.mcap.tmp",
    ):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "run-4.mcap").mkdir()
    want = [tmp_path / n for n in ("run.mcap", "run-2.mcap", "run-3.mcap", "run-10.mcap")]
    assert run_segments(tmp_path) == want  # a directory: its run's segments
    assert run_segments(tmp_path / "run.mcap") == want  # the first segment: with its siblings
    assert run_segments(tmp_path / "run-3.mcap") == [tmp_path / "run-3.mcap"]  # a later one: itself
    assert run_segments(tmp_path / "other.mcap") == [tmp_path / "other.mcap"]
    assert run_segments(tmp_path / "none.mcap") == [] and run_segments(tmp_path / "nodir") == []
    (tmp_path / "run.mcap").unlink()  # the first segment lost: the others still count
    assert run_segments(tmp_path) == want[1:]


def test_read_run_reads_killed_and_finished_segments_in_order(tmp_path):
    write_segment(tmp_path / "run.mcap", range(0, 40), finish=False)
    write_segment(tmp_path / "run-2.mcap", range(45, 60), finish=False)
    write_segment(tmp_path / "run-3.mcap", range(63, 80), finish=True)
    run = read_run(tmp_path)
    assert [(Path(s.path).name, s.finished, s.messages) for s in run.segments] == [
        ("run.mcap", False, 40),
        ("run-2.mcap", False, 15),
        ("run-3.mcap", True, 17),
    ]
    assert [e.data["seq"] for e in run.entries] == [*range(0, 40), *range(45, 60), *range(63, 80)]
    assert not run.finished
    assert run.metadata["dmpc.run"]["segment"] == "run.mcap"  # the first segment's wins
    assert [m.data["seq"] for m in run.messages(valid_only=True)] == [
        e.data["seq"] for e in run.entries
    ]
    assert len(run.by_topic()[STATE_KEY]) == 72
    assert [s.messages for s in read_run(tmp_path / "run-2.mcap").segments] == [15]  # a file alone
    with pytest.raises(FileNotFoundError):
        read_run(tmp_path / "missing")


def test_report_reads_a_run_directory_of_segments(tmp_path):
    """``launch.py report DIR`` with a killed and a finished segment (synthetic files)."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    write_segment(run_dir / "run.mcap", range(0, 50), finish=False)
    write_segment(run_dir / "run-2.mcap", range(60, 120), finish=True)
    out = tmp_path / "report"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), "report", str(run_dir), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((out / "report.json").read_text())
    assert [
        (Path(s["path"]).name, s["finished"], s["messages"]) for s in data["runs"][0]["segments"]
    ] == [("run.mcap", False, 50), ("run-2.mcap", True, 60)]
    md = (out / "report.md").read_text()
    assert "`run/run.mcap` + `run-2.mcap`" in md and "recording unfinished" in md


# -- the recorder's flush rule, without processes -----------------------------------------
def _on_disk(path: Path) -> list:
    """The bus messages a reader gets from the file now (the writer still running, so
    flushed data only; the Foxglove topics derived from them left out)."""
    return [e.data for e in read_recording(str(path)).entries if "/foxglove/" not in e.topic]


def test_recorder_flushes_after_its_interval_and_after_each_plant_event(tmp_path):
    path = tmp_path / "r.mcap"
    writer = McapRecorderWriter(str(path))
    rec = Recorder(Keys("rov0"), writer, flush_interval_s=0.3)
    rec.start()
    try:
        t0 = time.monotonic()
        rec.enqueue(STATE_KEY, state_payload(0), time.time_ns())
        assert wait_for(lambda: any(d.get("seq") == 0 for d in _on_disk(path)), 5.0)
        took = time.monotonic() - t0
        assert 0.25 <= took <= 2.0, f"flushed after {took:.2f} s with a 0.3 s interval"
        # a plant event is flushed at once, with what came before it
        rec.flush_interval_s = 60.0
        rec.enqueue(STATE_KEY, state_payload(1), time.time_ns())
        rec.enqueue("dmpc/rov0/event/plant", event_payload("started"), time.time_ns())
        assert wait_for(
            lambda: [d.get("kind", d.get("seq")) for d in _on_disk(path)] == [0, 1, "started"], 5.0
        )
        # another source's event waits for the interval like any message
        rec.enqueue("dmpc/rov0/event/surge", event_payload("stale", source="surge"), time.time_ns())
        time.sleep(0.5)
        assert len(_on_disk(path)) == 3
        assert rec.flushes == 2 and rec.max_flush_lag_s < 2.0
    finally:
        rec.stop()
        writer.finish()
    assert [d.get("kind", d.get("seq")) for d in _on_disk(path)] == [0, 1, "started", "stale"]


# -- real runs ------------------------------------------------------------------------------
def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _proc_stat(pid: int):
    """(state, ppid, pgrp, session) of a process, or None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[1]), int(fields[2]), int(fields[3])


def processes_in_sessions(sessions: set) -> list[str]:
    """Live (non-zombie) processes in any of ``sessions``: launch.py starts each child in a
    session of its own, so this finds whatever a child started too, reparented or not."""
    out = []
    for pid, cmd in command_lines().items():
        st = _proc_stat(pid)
        if st and st[0] != "Z" and st[3] in sessions:
            out.append(f"{pid} {cmd}")
    return out


class LaunchRun:
    """launch.py as a real process in a session of its own (as a terminal's foreground
    job), a Zenoh client of its router seeing its states, and cleanup that kills whatever
    is left of the run."""

    def __init__(self, tmp_path: Path, *args):
        self.out = tmp_path / "run"
        self.port = free_port()
        self.err_path = tmp_path / "launch.err"
        self._err = open(self.err_path, "w+")
        self._out = open(tmp_path / "launch.out", "w+")
        self.popen = subprocess.Popen(
            launch_cmd(self.out, self.port, *args),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=self._err,
            text=True,
            start_new_session=True,
        )
        self.states: list[tuple[int, float]] = []  #: (seq, monotonic time the client got it)
        self.sessions = {self.popen.pid}
        self._session = None
        self._sub = None

    def subscribe(self, timeout: float = 60.0) -> None:
        import zenoh

        from common.bus.transport import make_config

        assert (
            wait_for(lambda: _port_open(self.port) or self.popen.poll() is not None, timeout, 0.05)
            and self.popen.poll() is None
        ), self.stderr()[-2000:]
        self._session = zenoh.open(
            make_config(connect=[f"tcp/127.0.0.1:{self.port}"], mode="client")
        )
        self._sub = self._session.declare_subscriber(STATE_KEY, self._on_state)

    def _on_state(self, sample) -> None:
        try:
            seq = json.loads(bytes(sample.payload))["seq"]
        except (ValueError, KeyError, TypeError):
            return
        self.states.append((seq, time.monotonic()))

    def wait_states(self, n: int, timeout: float = 180.0) -> None:
        assert (
            wait_for(lambda: len(self.states) >= n or self.popen.poll() is not None, timeout, 0.01)
            and len(self.states) >= n
        ), (
            f"{len(self.states)} states seen; launch exit {self.popen.poll()}: "
            f"{self.stderr()[-2000:]}"
        )
        self.note_sessions()

    def note_sessions(self) -> None:
        """Remember the sessions of the run's processes (to find orphans later)."""
        for line in processes_of_run(self.port):
            st = _proc_stat(int(line.split()[0]))
            if st:
                self.sessions.add(st[3])

    def pid_of(self, needle: str) -> int | None:
        for pid, cmd in command_lines().items():
            if f"tcp/127.0.0.1:{self.port}" in cmd and needle in cmd:
                return pid
        return None

    def left(self) -> list[str]:
        return sorted(set(processes_of_run(self.port)) | set(processes_in_sessions(self.sessions)))

    def stderr(self) -> str:
        return self.err_path.read_text()  # launch.py writes to the file itself

    def close(self) -> None:
        """Stop everything of the run that is still there (SIGKILL), then the client."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._session is not None:
            self._session.close()
            self._session = None
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(30)
        for line in self.left():
            try:
                os.kill(int(line.split()[0]), signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._err.close()
        self._out.close()


def _seqs(entries) -> list[int]:
    """The recorded states' steps, a lockstep plant's re-sent copies aside (it re-sends a
    step's state when its plans are long in coming: on a busy machine, step 0's)."""
    states = [
        e for e in entries if e.topic == STATE_KEY and isinstance(e.data, dict) and "seq" in e.data
    ]
    return [e.data["seq"] for e in first_copies(states)]


# -- SIGKILL of the recorder mid-run ---------------------------------------------------------
@pytest.fixture(scope="module")
def killed_recorder_run(tmp_path_factory):
    """One lockstep run of 20 s; the recorder SIGKILLed at step 100 of 200 (its successor
    records the second half). Everything the tests check is collected here, then the run
    is stopped."""
    tmp = tmp_path_factory.mktemp("sigkill")
    run = LaunchRun(tmp, "--duration", "20")
    try:
        run.subscribe()
        run.wait_states(100)
        pid = run.pid_of(" -m recorder recorder ")
        assert pid, "no recorder process found"
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        seen_at_kill = [(s, t) for s, t in run.states if t <= t_kill]
        run.popen.wait(180)
        time.sleep(0.2)  # the client's last states
        killed = tmp / "killed" / "run.mcap"  # the killed file alone, for the report
        killed.parent.mkdir()
        shutil.copyfile(run.out / "run.mcap", killed)
        yield {
            "run": run,
            "t_kill": t_kill,
            "seen_at_kill": seen_at_kill,
            "seen": list(run.states),
            "code": run.popen.returncode,
            "stderr": run.stderr(),
            "killed_copy": killed,
            "tmp": tmp,
        }
    finally:
        run.close()


def test_sigkill_of_the_recorder_keeps_every_flushed_message_and_report_reads_it(
    killed_recorder_run,
):
    r = killed_recorder_run
    run = r["run"]
    assert run.left() == [], "processes left behind"
    rec = read_recording(str(run.out / "run.mcap"))
    assert not rec.finished  # killed: recovered by the stream reader
    seqs = _seqs(rec.entries)
    assert seqs and seqs == list(range(len(seqs))), (
        "the recovered states are not a contiguous prefix from step 0"
    )
    # every state the recorder had for longer than its flush interval (plus its lag
    # allowance) before the kill is in the file
    old_enough = [
        s
        for s, t in r["seen_at_kill"]
        if t <= r["t_kill"] - FLUSH_INTERVAL_S - RECORDER_LAG_ALLOWANCE_S
    ]
    assert old_enough and seqs[-1] >= max(old_enough), (
        f"last recovered step {seqs[-1]}, but step {max(old_enough)} was seen more than "
        f"{FLUSH_INTERVAL_S + RECORDER_LAG_ALLOWANCE_S:g} s before the kill"
    )
    # what the kill lost, measured: states seen before the kill that are not in the file
    last_seen, _ = max(r["seen_at_kill"])
    first_lost_t = min((t for s, t in r["seen_at_kill"] if s > seqs[-1]), default=r["t_kill"])
    print(
        f"\nSIGKILL of the recorder at step {last_seen}: {len(seqs)} states recovered "
        f"(0..{seqs[-1]}), {last_seen - seqs[-1]} lost; "
        f"the oldest lost state was seen {r['t_kill'] - first_lost_t:.2f} s before the kill; "
        f"{len(rec.entries)} messages recovered in all"
    )
    # the summary (whatever the run's outcome) lists the killed segment as it was read
    s = load_summary(run.out)
    assert s["recording_segments"][0] == {
        "path": str(run.out / "run.mcap"),
        "finished": False,
        "messages": len(rec.entries),
    }
    assert s["recording_finished"] is False
    # the project's report tool reads the killed file alone and draws its figures
    out = r["tmp"] / "report-killed"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "launch.py"),
            "report",
            str(r["killed_copy"]),
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((out / "report.json").read_text())
    assert data["runs"][0]["segments"] == [
        {"path": str(r["killed_copy"]), "finished": False, "messages": len(rec.entries)}
    ]
    for fig in ("fig3_trajectories.png", "fig4_axes.png", "fig6_controls.png"):
        assert fig in data["figures"] and (out / fig).stat().st_size > 10_000
    assert "recording unfinished" in (out / "report.md").read_text()


def test_a_killed_recorder_is_restarted_into_the_next_segment(killed_recorder_run):
    """launch.py's supervisor restarts the dead recorder with --out <run dir>/run-2.mcap;
    the run carries on to its end and the summary covers both segments."""
    r = killed_recorder_run
    run = r["run"]
    assert r["code"] == 0, r["stderr"][-3000:]
    first, second = run.out / "run.mcap", run.out / "run-2.mcap"
    assert second.exists(), "no run-2.mcap: the recorder was not restarted"
    assert run_segments(run.out) == [first, second]
    rec1, rec2 = read_recording(str(first)), read_recording(str(second))
    assert not rec1.finished and rec2.finished
    s1, s2 = _seqs(rec1.entries), _seqs(rec2.entries)
    assert s2 and s2[0] > s1[-1] and s2 == list(range(s2[0], s2[0] + len(s2))), (
        "the new segment does not carry on after the killed one"
    )
    assert s2[-1] == 200 and rec2.by_topic()[STATE_KEY][-1].data["final"]
    s = load_summary(run.out)
    assert s["recording_segments"] == [
        {"path": str(first), "finished": False, "messages": len(rec1.entries)},
        {"path": str(second), "finished": True, "messages": len(rec2.entries)},
    ]
    assert s["recording_gaps"] == ([[s1[-1] + 1, s2[0] - 1]] if s2[0] > s1[-1] + 1 else [])
    assert s["completed"] is True and s["interrupted"] is False
    assert [(x["role"], x["attempt"]) for x in s["restarts"]] == [
        ("recorder", 1)
    ] and "SIGKILL" in s["restarts"][0]["reason"]
    # the report of the run directory reads both segments
    out = r["tmp"] / "report-run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), "report", str(run.out), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((out / "report.json").read_text())
    assert [seg["finished"] for seg in data["runs"][0]["segments"]] == [False, True]


# -- Ctrl-C ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "clock", ["lockstep", pytest.param("realtime", marks=pytest.mark.realtime)]
)
@pytest.mark.parametrize("target", ["process", "group"])
def test_ctrl_c_stops_everything_with_a_finished_recording(tmp_path, clock, target):
    """SIGINT to launch.py mid-run (to the process alone, or to its process group as a
    terminal's Ctrl-C does): every process of the run gone within 5 s, a finished MCAP, a
    summary of what ran, exit 130. A client joining the --listen endpoint sees the run."""
    run = LaunchRun(tmp_path, "--duration", "120", "--clock", clock)
    try:
        run.subscribe()
        run.wait_states(25)
        assert run.pid_of(" -m recorder recorder ") and run.pid_of(" -m plant plant ")
        assert len(run.sessions) >= 8  # launch.py, the plant, five agents, the recorder
        t0 = time.monotonic()
        if target == "group":
            os.killpg(run.popen.pid, signal.SIGINT)
        else:
            run.popen.send_signal(signal.SIGINT)
        code = run.popen.wait(STOP_WITHIN_S + 10)
        t_exit = time.monotonic() - t0
        assert wait_for(lambda: not run.left(), STOP_WITHIN_S + 5, 0.05), run.left()
        t_gone = time.monotonic() - t0
        print(
            f"\nCtrl-C ({target}, {clock}): launch.py exited after {t_exit:.2f} s, "
            f"every process gone after {t_gone:.2f} s"
        )
        assert code == 130, run.stderr()[-2000:]
        assert t_gone <= STOP_WITHIN_S, f"processes gone {t_gone:.2f} s after SIGINT"
        seen = max(s for s, _ in run.states)
    finally:
        run.close()
    assert "launch.py: interrupted" in run.stderr() and "Traceback" not in run.stderr()
    rec = read_recording(str(run.out / "run.mcap"))
    assert rec.finished  # the indexed reader read it: no recovery needed
    states = _seqs(rec.entries)
    assert states == list(range(len(states))) and len(states) >= 25 and states[-1] >= seen
    plant_events = [e.data for e in rec.by_topic()["dmpc/rov0/event/plant"]]
    assert any(e["kind"] == "stopped" for e in plant_events), (
        "the plant's end is not in the recording"
    )
    s = load_summary(run.out)
    assert s["interrupted"] is True and s["completed"] is False and s["clock"] == clock
    assert (
        s["steps"] == len(rec.by_topic()["dmpc/rov0/thrust"])
        and len(states) - 1 <= s["steps"] <= len(states)
        and s["steps"] < 1200
    )
    assert s["recording_segments"] == [
        {"path": str(run.out / "run.mcap"), "finished": True, "messages": len(rec.entries)}
    ]
    assert s["recording_finished"] is True and s["recording_gaps"] == []


def test_an_hour_long_mission_starts_as_fast_as_a_short_one_and_stops_on_ctrl_c(tmp_path):
    """--duration 3600: the planner plans the target a window at a time, so the run starts
    stepping in seconds (one optimisation of the whole hour took minutes); Ctrl-C after a
    few windows writes the summary, the recording has the planner's windows in order, each
    one's first state the previous one's, and nothing is left running."""
    t0 = time.monotonic()
    run = LaunchRun(tmp_path, "--duration", "3600")
    try:
        run.subscribe()
        run.wait_states(1, timeout=120)
        to_step0 = time.monotonic() - t0
        run.wait_states(260)  # into the third window
        run.popen.send_signal(signal.SIGINT)
        code = run.popen.wait(STOP_WITHIN_S + 10)
        assert wait_for(lambda: not run.left(), STOP_WITHIN_S + 5, 0.05), run.left()
    finally:
        run.close()
    print(f"\n3600 s mission: step 0 after {to_step0:.1f} s")
    # measured 4.5 s to ready on this 2-core machine (bench.mission); the whole-run
    # optimisation took 38 s for 200 s and grew with the mission
    assert to_step0 < 60, to_step0
    assert code == 130 and "Traceback" not in run.stderr()
    summary = json.loads((run.out / "summary.json").read_text())
    # on the path by 5 s (3.4 s in the default run), then as the default run (the last
    # 10 s: 0.019 cm mean, 2026-12-21)
    assert summary["steps"] >= 250 and summary["joined_s"] <= 5.0
    assert summary["tracking"]["path"]["last"]["mean_m"] < 0.0005
    rec = read_recording(str(run.out / "run.mcap"))
    targets = [e.data for e in rec.by_topic()["dmpc/rov0/target"]]
    first = {}
    for w in targets:
        first.setdefault(w["window"], w)
    windows = [first[i] for i in sorted(first)]
    assert [w["window"] for w in windows] == list(range(len(windows))) and len(windows) >= 3
    assert [w["seq"] for w in windows] == [100 * i for i in range(len(windows))]
    for prev, nxt in zip(windows, windows[1:], strict=False):
        assert nxt["x"][0] == prev["x"][nxt["seq"] - prev["seq"]]
        assert prev["reason"] in ("start", "ahead") and prev["status"] == "Solve_Succeeded"


_SIGNAL_UNDER_LOCK = """
import os, signal, sys
from common.process.lifecycle import Stop
stop = Stop()
with stop.handling():
    # the main thread inside the lock that setting the stop's event takes, as when a second
    # signal comes inside the first one's handler: the handler runs here, in this thread
    with stop.event._cond:
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10000):  # the handler runs between two of these bytecodes
            pass
        print("seen at once" if stop else "not seen", flush=True)
    print("set" if stop.wait(5.0) else "never set", stop.signal_name, flush=True)
"""


def test_a_signal_that_comes_while_the_stop_lock_is_held_does_not_hang_the_process():
    """A signal handler runs in the main thread between two bytecodes, possibly while that
    thread holds the lock that setting the stop's event takes (two SIGTERMs a moment apart
    hung launch.py so for good). The handler takes no lock: the process sees the stop at
    once, the event is set as soon as the lock is free, and the process ends."""
    proc = subprocess.run(
        [sys.executable, "-c", _SIGNAL_UNDER_LOCK], cwd=ROOT,
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[:2] == ["seen at once", "set SIGTERM"], proc.stdout
