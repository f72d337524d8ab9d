"""Scheduling tiers (common.process.priority): the plan launch.py makes, with and without the
privilege to raise priorities, and what real processes of a run are given (read back from
/proc). A restarted controller's warm-up tier is checked in test_faults.py (the killed run)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e import launch_cmd, load_summary, processes_of_run, wait_for, wait_no_processes

from common.bus.transport import free_port
from common.process import priority
from common.process.priority import Tier

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0


def test_tiers_round_trip_through_the_environment():
    for tier in (Tier(-10), Tier(0, 50), Tier(7)):
        assert Tier.decode(tier.encode()) == tier
    with pytest.raises(ValueError, match="nice:N or fifo:P"):
        Tier.decode("fast")


def test_without_privilege_every_tier_stays_at_the_launchers_and_rt_is_refused(monkeypatch):
    def refuse(pid, tier):
        if tier.rt or tier.nice < os.getpriority(os.PRIO_PROCESS, 0):
            raise PermissionError("not permitted")

    monkeypatch.setattr(priority, "apply", refuse)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    t = priority.plan_tiers()
    assert not t.permitted and t.enabled
    assert t.control == t.warmup == Tier(base)  # a given-up priority could not be taken back
    assert t.record.nice >= base and t.background.nice >= base
    assert "CAP_SYS_NICE" in t.note and t.summary()["permitted"] is False
    with pytest.raises(ValueError, match="--rt-priority 20 needs root or CAP_SYS_NICE"):
        priority.plan_tiers(rt_priority=20)
    # a wall-clock run asks for SCHED_FIFO only by default: it falls back, no error
    assert priority.plan_tiers(realtime=True).control == Tier(base)


def test_a_wall_clock_run_gets_sched_fifo_by_default_and_lockstep_does_not(monkeypatch):
    applied = []
    monkeypatch.setattr(priority, "apply", lambda pid, tier: applied.append(tier))
    assert priority.plan_tiers(realtime=True).control.rt == priority.AUTO_RT_PRIORITY
    assert priority.plan_tiers(realtime=False).control == Tier(priority.CONTROL_NICE)
    assert priority.plan_tiers(0, realtime=True).control == Tier(priority.CONTROL_NICE)
    assert priority.plan_tiers(7, realtime=False).control.rt == 7
    assert [t.rt for t in applied] == [priority.AUTO_RT_PRIORITY, None, None, 7]


def test_off_keeps_everything_as_it_is(monkeypatch):
    monkeypatch.setattr(priority, "apply", lambda pid, tier: pytest.fail("nothing may be applied"))
    t = priority.plan_tiers(enabled=False)
    assert not t.enabled and t.control == t.record == t.warmup
    assert "off" in t.describe()


def test_a_started_process_takes_its_ready_tier_from_the_environment(monkeypatch):
    applied = []
    monkeypatch.setattr(priority, "apply", lambda pid, tier: applied.append((pid, tier)))
    monkeypatch.delenv(priority.READY_ENV, raising=False)
    assert priority.become_ready() is None and applied == []
    monkeypatch.setenv(priority.READY_ENV, "nice:-10")
    assert priority.become_ready() is None and applied == [(os.getpid(), Tier(-10))]
    monkeypatch.setenv(priority.READY_ENV, "bogus")
    assert "could not take the control tier" in priority.become_ready()


def test_thread_nice_values_are_read_from_proc():
    assert priority.nice_of_threads(os.getpid()) and set(priority.nice_of_threads(os.getpid())) <= {
        os.getpriority(os.PRIO_PROCESS, 0)
    } | set(range(-20, 20))
    assert priority.nice_of_threads(2**22 + 12345) == []


def zenoh_watchdog(pid: int, tid: int) -> bool:
    """Whether thread ``tid`` is one of Zenoh's shared-memory watchdogs ("Watchdog
    Confirmator", "Watchdog Validator"), which Zenoh starts itself, lazily, at the first
    large payload, under SCHED_FIFO 1: in no tier of the run, and too small to matter."""
    try:
        return Path(f"/proc/{pid}/task/{tid}/comm").read_text().startswith("Watchdog")
    except OSError:
        return False


def roles_of_run(port: int) -> dict[str, int]:
    """role -> pid of the processes of the run on ``port`` (launch.py included)."""
    out = {}
    for line in processes_of_run(port):
        pid, cmd = line.split(" ", 1)
        if "launch.py" in cmd:
            out["launch"] = int(pid)
            continue
        for role in ("recorder", "plant", "surge", "heave", "roll", "pitch", "yaw"):
            if f" {role} " in f" {cmd} ":
                out[role] = int(pid)
    return out


@pytest.mark.realtime
@pytest.mark.skipif(
    not ROOT_USER, reason="the tiers above the launcher's need root or CAP_SYS_NICE"
)
@pytest.mark.parametrize(
    ("given", "rt"),
    [(0, None), (None, priority.AUTO_RT_PRIORITY)],
    ids=["nice", "sched_fifo_by_default"],  # (a given P: the same path, unit-tested above)
)
def test_every_process_of_a_run_is_in_its_tier(tmp_path, given, rt):
    """Read back from /proc in a running realtime run: every thread of the plant, the
    controllers and launch.py (the router) in the control tier (SCHED_FIFO 10 unless
    --rt-priority says otherwise, nice -10 with --rt-priority 0), the recorder at nice 0;
    the summary says so."""
    out, port = tmp_path / "run", free_port()
    args = ["--duration", "8", "--clock", "realtime"]
    args += ["--rt-priority", str(given)] if given is not None else []
    err = open(tmp_path / "launch.err", "w")
    p = subprocess.Popen(
        launch_cmd(out, port, *args),
        stdout=subprocess.DEVNULL,
        stderr=err,
        text=True,
        start_new_session=True,
    )
    try:
        assert wait_for(
            lambda: (
                "processes ready" in (tmp_path / "launch.err").read_text() or p.poll() is not None
            ),
            240,
        )
        assert p.poll() is None, (tmp_path / "launch.err").read_text()[-2000:]
        time.sleep(1.0)
        roles = roles_of_run(port)
        assert set(roles) == {
            "launch",
            "recorder",
            "plant",
            "surge",
            "heave",
            "roll",
            "pitch",
            "yaw",
        }, roles
        for role, pid in roles.items():
            ours = [t for t in priority.threads_of(pid) if not zenoh_watchdog(pid, t)]
            nices = set(priority.nice_of_threads(pid, ours))
            policies = {os.sched_getscheduler(t) for t in ours}
            if role == "recorder":
                assert nices == {priority.RECORD_NICE} and policies == {os.SCHED_OTHER}, (
                    role,
                    nices,
                    policies,
                )
            elif rt:
                assert policies == {os.SCHED_FIFO}, (role, policies)
                assert {os.sched_getparam(t).sched_priority for t in ours} == {rt}
            else:
                assert nices == {priority.CONTROL_NICE} and policies == {os.SCHED_OTHER}, (
                    role,
                    nices,
                    policies,
                )
        assert p.wait(120) == 0, (tmp_path / "launch.err").read_text()[-2000:]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        err.close()
    s = load_summary(out)["priorities"]
    assert s["enabled"] and s["permitted"]
    assert s["tiers"]["control"] == {"nice": priority.CONTROL_NICE, "rt": rt}
    assert s["tiers"]["plan"] == {"nice": priority.PLAN_NICE, "rt": None}
    assert s["roles"]["planner"] == "plan"  # above other work, below the loop
    assert (
        s["roles"]["recorder"] == "record"
        and s["roles"]["heave"] == "warmup, then control"
        and s["roles"]["launch"] == "control"
    )
    assert wait_no_processes(port) == []


def test_the_background_tier_only_ever_lowers_a_process():
    """launch.py report puts itself in the background tier (nice 10); a process that was
    already lower stays where it was."""
    code = (
        "import os; from common.process import priority; "
        "priority.lower_to(priority.BACKGROUND_NICE); print(os.getpriority(os.PRIO_PROCESS, 0))"
    )
    base = os.getpriority(os.PRIO_PROCESS, 0)
    for start in (0, 15):  # nice -n is relative to ours
        out = subprocess.run(
            ["nice", "-n", str(start), sys.executable, "-c", code],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr
        assert int(out.stdout) == max(min(base + start, 19), priority.BACKGROUND_NICE)
