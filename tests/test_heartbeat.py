"""The heartbeat: a main loop that stops while its Zenoh session runs is found and restarted
(or, for a process that cannot be restarted, fails the run in one line). In-process checks
of the beat and the pulse first, then real processes over Zenoh (``--freeze``)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from e2e import ROOT, load_summary, run_launch, wait_no_processes

from common.process import heartbeat
from common.recording.mcap_io import read_run
from common.reference.path import HelixPath


def test_the_pulse_beats_only_while_the_loop_does():
    """A loop that beats keeps the pulse going on the supervisor's pipe (and one beat in
    BUS_EVERY on the bus); one silent past STALL_S stops it, unless it said it is busy
    for longer; it resumes with the loop's next beat."""
    import os

    r, w = os.pipe()
    os.set_blocking(r, False)
    sent: list[int] = []

    def beats() -> int:
        try:
            return len(os.read(r, 4096))
        except BlockingIOError:
            return 0

    pulse = heartbeat.Pulse(sent.append, fd=w).start()
    try:
        n = 0
        for _ in range(8):  # a loop beating every 0.1 s for 0.8 s
            heartbeat.beat()
            time.sleep(0.1)
        n += beats()
        assert n >= 2  # 0.8 s at 4 Hz, on a busy machine too
        time.sleep(heartbeat.STALL_S + 3 * heartbeat.PERIOD_S)  # the loop stops
        n += beats()
        time.sleep(4 * heartbeat.PERIOD_S)
        assert beats() == 0  # nothing while it is stuck
        with heartbeat.busy(3.0):  # a long solve, said first
            with heartbeat.busy(0.1):  # a short one inside: the outer allowance stays
                pass
            time.sleep(1.5)
            assert beats() >= 3
        heartbeat.beat()
        time.sleep(3 * heartbeat.PERIOD_S)
        assert beats() >= 1
        # the bus gets one beat in BUS_EVERY
        assert 1 <= len(sent) <= pulse.beats // heartbeat.BUS_EVERY + 1 and pulse.beats > len(sent)
    finally:
        pulse.stop()
        os.close(r)
        os.close(w)


def test_freeze_specs_are_checked():
    roles = ("plant", "surge")
    assert heartbeat.parse_freeze(None, roles) is None
    assert heartbeat.parse_freeze("surge@8.5", roles) == ("surge", 8.5)
    for bad in ("surge", "sway@1", "surge@-1", "surge@x", "surge@nan", "@3"):
        with pytest.raises(ValueError, match="invalid --freeze"):
            heartbeat.parse_freeze(bad, roles)


def test_a_bad_freeze_flag_is_one_line_and_exit_2(tmp_path):
    p = subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), "--freeze", "sway@3", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "invalid --freeze 'sway@3'" in p.stderr.strip().splitlines()[-1]


def test_a_frozen_process_blocks_only_its_loop():
    """--freeze blocks the loop at its first step at or after T, in the first attempt
    only; other threads of the process run on."""
    heartbeat.configure("surge", ("surge", 1.0))
    try:
        loop = threading.Thread(
            target=lambda: [heartbeat.step(k * 0.1) for k in range(20)], daemon=True
        )
        loop.start()
        loop.join(1.0)
        assert loop.is_alive()  # blocked at t = 1.0 s, for good
        assert heartbeat.loop_age_s() > 0.5 or not heartbeat.loop_alive()
    finally:
        heartbeat.configure("surge", None)


def hang_to_restart_s(run, role: str) -> tuple[float, float]:
    """(s from the frozen process's last plan to its restart, s to its successor's ready)
    from the recording alone: the restart event's data and the plans' stamps."""
    msgs = run.messages(valid_only=True)
    restart = [m.data for m in msgs if "/event/" in m.topic and m.data["kind"] == "restart"]
    assert len(restart) == 1, restart
    d = restart[0]["data"]
    plans = [m.data for m in msgs if m.topic.endswith(f"/plan/{role}")]
    before = max(p["stamp_ns"] for p in plans if p["stamp_ns"] < d["wall_ns"])
    return (d["wall_ns"] - before) / 1e9, (restart[0]["stamp_ns"] - before) / 1e9


def test_a_deadlocked_agent_loop_is_restarted_within_seconds(tmp_path):
    """--freeze surge@8 (lockstep): surge's loop blocks while its session runs (its
    liveliness token stays); launch.py finds it by its heartbeat within 2 s, kills and
    restarts it, and the run completes and tracks. Every process's heartbeat is recorded."""
    out = tmp_path / "run"
    proc, port = run_launch(out, "--duration", "20", "--freeze", "surge@8")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert wait_no_processes(port) == []
    s = load_summary(out)
    assert s["completed"] and s["steps"] == 200
    assert [(r["role"], r["reason"].split(":")[0]) for r in s["restarts"]] == [
        ("surge", "hung (its main loop stopped")
    ]
    assert s["restarts"][0]["step"] == 80  # frozen at t = 8 s: its last plan was step 79
    run = read_run(out)
    found, back = hang_to_restart_s(run, "surge")
    print(f"\nsurge's loop hung; restarted {found:.2f} s later, ready {back:.2f} s later")
    # STALL_S + PERIOD_S + MISSED_S = 2 s by design, plus a supervisor pass and a pipe
    # read (0.2 s, 0.1 s)
    assert found <= heartbeat.STALL_S + heartbeat.PERIOD_S + heartbeat.MISSED_S + 0.5
    assert back <= 10.0  # loose sanity bound only: a warm start is ~3 s
    topics = {m.topic for m in run.messages(valid_only=True)}
    for role in ("plant", "planner", "recorder", "surge", "heave", "roll", "pitch", "yaw"):
        assert f"dmpc/rov0/heartbeat/{role}" in topics, role
    states = [m.data for m in run.messages(valid_only=True) if m.topic.endswith("/truth")]
    t = np.array([x["t"] for x in states])
    p = np.array([x["eta"][:3] for x in states])
    e = np.linalg.norm(p - HelixPath().position(t), axis=1)[t >= 10.0]
    # lockstep: the plant waited for it; measured 0.0193 cm RMS from 10 s on, as without
    # the freeze (2026-12-21)
    assert float(np.sqrt(np.mean(e**2))) <= 0.0004


def test_a_deadlocked_plant_fails_the_run_in_one_line(tmp_path):
    """The plant cannot be restarted: its hung loop ends the run with exit code 1, one
    line naming it, a finished recording and no process left."""
    out = tmp_path / "run"
    t0 = time.monotonic()
    proc, port = run_launch(out, "--duration", "30", "--freeze", "plant@5")
    took = time.monotonic() - t0
    assert proc.returncode == 1, proc.stderr[-3000:]
    last = [x for x in proc.stderr.splitlines() if x.startswith("launch.py: error")]
    assert last and "plant hung (its main loop stopped" in last[-1], proc.stderr[-2000:]
    assert "cannot be restarted" in last[-1] and "Traceback" not in proc.stderr
    assert wait_no_processes(port) == []
    assert read_run(out).finished and took < 120  # loose sanity bound only


def test_a_restarted_process_not_ready_in_time_is_a_failure(tmp_path):
    """A restart whose process has not declared its token within the timeout is one line
    naming it, its restart and its last output."""
    from common.bus.keys import Keys
    from supervisor.restart import Restarter

    class Node:
        keys = Keys("rov0")

        def subscribe(self, key, callback):
            pass

    class Sup:
        beats: dict = {}

        def tail(self, role):
            return "[surge] building"

    r = Restarter(Sup(), Node(), 3, tmp_path, ready_timeout=5.0)
    d = {"role": "surge", "attempt": 1, "limit": 3, "reason": "killed by SIGKILL", "step": 40}
    r.pending["surge"] = {**d, "wall_ns": time.time_ns() - 4_000_000_000}
    assert r.not_ready("surge") is None  # 4 s of 5
    r.pending["surge"]["wall_ns"] = time.time_ns() - 6_000_000_000
    text = r.not_ready("surge")
    assert text == (
        "surge, restarted at step 40 (killed by SIGKILL), was not ready within 5 s: "
        "[surge] building"
    )
    r.ready.add("surge")
    assert r.not_ready("surge") is None


def test_a_host_cut_off_past_the_lease_restarts_its_roles_once_back(tmp_path):
    """A joined host's supervisor (reachable: it sees the plant's token): while the run is
    out of reach it judges nobody, however long its processes are silent; back after a
    cut shorter than the lease it only starts their clocks over; back after one longer, it
    restarts each restartable process, with the reason said."""
    from common.bus.keys import Keys
    from common.process import priority
    from supervisor.procs import ProcSpec, Supervisor
    from supervisor.restart import LEASE_S, Restarter

    class Node:
        keys, role = Keys("rov0"), "supervisor"

        def __init__(self):
            self.up, self.events = True, []

        def subscribe(self, key, callback):
            pass

        def alive(self):
            return {"plant", "yaw"} if self.up else set()

        def event(self, kind, text, level="info", seq=0, t=0.0, data=None, stderr=True):
            self.events.append((kind, data))

    (tmp_path / "logs").mkdir()
    sup = Supervisor(tmp_path, priority.plan_tiers(0, False))
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    sup.start(ProcSpec("yaw", sleeper, restartable=True))
    node = Node()
    r = Restarter(sup, node, 3, tmp_path, 60.0, reachable=lambda: "plant" in node.alive())
    try:
        first = sup.procs["yaw"].popen.pid
        assert r.check() is None and "yaw" in r.ready
        node.up = False  # the link goes
        for _ in range(3):
            assert r.check() is None
        r.cut_since -= 5.0  # 5 s out of reach: under the lease
        node.up = True
        assert r.check() is None and sup.procs["yaw"].popen.pid == first
        node.up = False
        r.check()
        r.cut_since -= LEASE_S + 2.0  # past the lease
        node.up = True
        assert r.check() is None
        assert sup.procs["yaw"].popen.pid != first and r.count == {"yaw": 1}
        assert "cut off from the run for 12 s" in r.pending["yaw"]["reason"]
    finally:
        sup.stop(list(sup.procs), grace=1.0)


class _Bus:
    """Stands in for a Node where only the subscription is wanted (beats come on a pipe)."""

    def subscribe(self, key, callback):
        pass

    class keys:
        heartbeat_any = "dmpc/rov0/heartbeat/*"


def _sleeper_and_spinner(idle: bool):
    """A child that never beats: it sleeps (a deadlocked loop), or, pinned to one CPU under
    SCHED_IDLE beside a spinner there, it is ready to run and starved."""
    import os

    cpu = sorted(os.sched_getaffinity(0))[0]
    work = "while True: pass" if idle else "import time; time.sleep(60)"
    child = subprocess.Popen([sys.executable, "-c", work])
    spinner = None
    if idle:
        os.sched_setaffinity(child.pid, {cpu})
        os.sched_setscheduler(child.pid, os.SCHED_IDLE, os.sched_param(0))
        spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        os.sched_setaffinity(spinner.pid, {cpu})
    return child, spinner


@pytest.mark.parametrize("starved", [True, False], ids=["starved", "asleep"])
def test_a_silent_process_waiting_for_a_cpu_is_starved_not_hung(starved):
    """Real processes, the real /proc: a silent child ready to run but given no CPU
    (SCHED_IDLE beside a spinner on its CPU) is starved, not hung; a silent one that sleeps
    (a deadlocked loop) is hung as soon as MISSED_S has passed."""
    from supervisor import heartbeats as hb

    child, spinner = _sleeper_and_spinner(starved)
    try:
        beats = hb.Heartbeats(_Bus(), {})
        since = time.monotonic()
        found = None
        while found is None and time.monotonic() - since < heartbeat.MISSED_S + 2.0:
            found = beats.hung("recorder", child.pid, since)
            time.sleep(0.1)
        if starved:
            assert found is None and "recorder" in beats.starving
            assert beats.starved["recorder"] > heartbeat.MISSED_S + 1.5  # looked on
        else:
            assert found is not None and heartbeat.MISSED_S < found < heartbeat.MISSED_S + 0.5
            assert "recorder" not in beats.starving
    finally:
        for p in (child, spinner):
            if p is not None:
                p.kill()
                p.wait()


def test_a_starved_process_is_hung_after_starved_max_s(monkeypatch):
    """The forgiveness has a cap: past STARVED_MAX_S of silence, starved or not, it is hung."""
    from supervisor import heartbeats as hb

    monkeypatch.setattr(hb, "runnable", lambda pid: True)  # always waiting for a CPU
    beats = hb.Heartbeats(_Bus(), {})
    now = time.monotonic()
    assert beats.hung("surge", 1, now) is None  # beating
    assert beats.hung("surge", 1, now - 3.0) is None  # silent 3 s, starved
    assert beats.starving == {"surge"}
    silent = beats.hung("surge", 1, now - hb.STARVED_MAX_S - 1.0)
    assert silent is not None and silent > hb.STARVED_MAX_S
