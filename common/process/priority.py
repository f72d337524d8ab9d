"""Who gets the CPU when it is short: the scheduling tiers of a run's processes.

A robot's computer is shared (cameras, logging, a viewer, a restarted process warming up);
the loop that keeps the robot on its path must win the CPU when there is not enough. So
every process of a run is in one tier, set by launch.py (``Tiers``):

========== ============================================== ==========================
tier       processes                                      scheduling
========== ============================================== ==========================
control    the plant, the controllers, launch.py itself   SCHED_FIFO
           (its Zenoh router carries every message)       ``AUTO_RT_PRIORITY`` (10) in
                                                          a wall-clock run, nice
                                                          ``CONTROL_NICE`` (-10) in a
                                                          lockstep one; ``--rt-priority
                                                          P`` sets it (0: never FIFO)
warmup     a controller or the plant from its start until nice ``WARMUP_NICE`` (10)
           it is ready (imports, compiled code, solver
           build): a restart does not starve the running
           loop; it is promoted to control as it declares
           its liveliness token
plan       the planner (a window ahead is due seconds     nice ``PLAN_NICE`` (-5)
           ahead, but a replan or a new path's is due
           at the next step: beside other work at nice 0
           it must still get most of a core)
record     the recorder                                   nice ``RECORD_NICE`` (0)
background ``launch.py report``, anything that only reads nice ``BACKGROUND_NICE`` (10)
========== ============================================== ==========================

Other work on the machine runs at nice 0 unless told otherwise: the control tier's
CFS weight is then about nine times its own, the recorder's equal to it.

Raising a priority (a nice value below the launcher's, or SCHED_FIFO) needs root or
CAP_SYS_NICE. Without it the control tier stays at the launcher's nice value, the recorder
and the background go no lower than that, and the warm-up tier equals the control tier
(a process cannot be given back a priority it gave up): ``Tiers.permitted`` says which,
and summary.json records it (``priorities``). Linux keeps a nice value per thread, so a
tier is applied to every thread of a process (``apply``); threads started later inherit
it from the thread that starts them. The exception: Zenoh's shared-memory watchdogs
(threads "Watchdog Confirmator" and "Watchdog Validator"), which Zenoh starts lazily at
the first large payload (a planner window) under SCHED_FIFO 1 of its own accord. They are
left so: shared memory is what keeps a flood of large payloads cheap for the loop
(measured: 8 deadline misses under ``bench.fuzz --heavy-rate 120`` with it, 116 without).
"""

from __future__ import annotations

import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

CONTROL_NICE = -10  #: nice value of the control tier, when permitted
#: SCHED_FIFO priority of the control tier in a wall-clock run unless --rt-priority says
#: otherwise: low among real-time priorities, so that the kernel's own (e.g. its IRQ
#: threads at 50) still come first
AUTO_RT_PRIORITY = 10
WARMUP_NICE = 10  #: of a (re)started process until it is ready
RECORD_NICE = 0  #: of the recorder
#: of the planner: a CFS weight three times that of work at nice 0 (beside a CPU hog and
#: another run its windows ran out of their wall time at nice 0)
PLAN_NICE = -5
BACKGROUND_NICE = 10  #: of the report and other readers
#: the environment variable that tells a started process its tier once it is ready
READY_ENV = "DMPC_READY_PRIORITY"


@dataclass(frozen=True)
class Tier:
    """One scheduling tier: a nice value, or a SCHED_FIFO priority (``rt``, 1-99)."""

    nice: int
    rt: int | None = None

    def describe(self) -> str:
        return f"SCHED_FIFO {self.rt}" if self.rt else f"nice {self.nice}"

    def encode(self) -> str:
        """For ``READY_ENV``: 'nice:-10' or 'fifo:50'."""
        return f"fifo:{self.rt}" if self.rt else f"nice:{self.nice}"

    @staticmethod
    def decode(text: str) -> Tier:
        kind, _, value = text.partition(":")
        if kind == "fifo":
            return Tier(0, int(value))
        if kind == "nice":
            return Tier(int(value))
        raise ValueError(f"{READY_ENV}: expected nice:N or fifo:P, got {text!r}")


@dataclass(frozen=True)
class Tiers:
    """The run's tiers as launch.py could set them (``plan_tiers``)."""

    control: Tier
    warmup: Tier
    record: Tier
    background: Tier
    permitted: bool  #: whether priorities above the launcher's could be set
    enabled: bool = True  #: False: every process keeps the launcher's scheduling
    plan: Tier = field(default_factory=lambda: Tier(PLAN_NICE))  #: the planner's
    note: str = ""
    roles: dict = field(default_factory=dict)  #: role -> tier name, filled as they start

    def summary(self) -> dict:
        """For summary.json: the tiers, whether they were permitted, each role's tier."""
        d = asdict(self)
        return {
            "enabled": self.enabled,
            "permitted": self.permitted,
            "note": self.note,
            "roles": dict(self.roles),
            "tiers": {k: d[k] for k in ("control", "plan", "warmup", "record", "background")},
        }

    def describe(self) -> str:
        if not self.enabled:
            return "priorities off: every process at the launcher's scheduling"
        text = (
            f"control tier {self.control.describe()} (plant, controllers, router), "
            f"planner {self.plan.describe()}, recorder {self.record.describe()}, "
            f"warm-up {self.warmup.describe()}"
        )
        return text + (f" ({self.note})" if self.note else "")


def threads_of(pid: int) -> list[int]:
    """The thread ids of a process (empty if it is gone)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def apply(pid: int, tier: Tier) -> None:
    """Put every thread of ``pid`` in ``tier`` (threads that end meanwhile are skipped).
    Raises PermissionError when the tier needs a privilege this process lacks."""
    for tid in threads_of(pid) or [pid]:
        try:
            if tier.rt:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(tier.rt))
            else:
                if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                os.setpriority(os.PRIO_PROCESS, tid, tier.nice)
        except ProcessLookupError:
            continue


def nice_of_threads(pid: int, tids=None) -> list[int]:
    """The nice value of every thread of ``pid`` (or of its threads ``tids``; from /proc;
    for tests and checks)."""
    out = []
    for tid in threads_of(pid) if tids is None else tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        out.append(int(stat.rsplit(")", 1)[1].split()[16]))
    return out


def tiers_of_threads(pid: int) -> set[str]:
    """How the threads of ``pid`` are scheduled, each as a tier describes itself ('nice 10',
    'SCHED_FIFO 10'); for tests and checks. Threads that end meanwhile are skipped."""
    out = set()
    for tid in threads_of(pid):
        try:
            if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                out.add(Tier(0, os.sched_getparam(tid).sched_priority).describe())
                continue
        except OSError:
            continue
        out.update(Tier(n).describe() for n in nice_of_threads(pid, [tid]))
    return out


def plan_tiers(
    rt_priority: int | None = None, enabled: bool = True, realtime: bool = False
) -> Tiers:
    """The tiers this process (launch.py) can set, and launch.py itself put in the control
    tier (before it opens its Zenoh session, so that the router's threads inherit it).
    ``rt_priority``: SCHED_FIFO priority of the control tier (raises ValueError, one line,
    when it is not permitted); 0: never SCHED_FIFO; None: SCHED_FIFO ``AUTO_RT_PRIORITY``
    when ``realtime`` (the wall clock) and permitted, else the nice tiers."""
    base = os.getpriority(os.PRIO_PROCESS, 0)
    if not enabled or not sys.platform.startswith("linux"):
        same = Tier(base)
        note = "" if enabled else "turned off (--priorities off)"
        return Tiers(
            same,
            same,
            same,
            same,
            permitted=False,
            enabled=False,
            note=note or "scheduling tiers need Linux",
            plan=same,
        )
    note = ""
    if rt_priority is None and realtime:
        try:
            control = Tier(CONTROL_NICE, AUTO_RT_PRIORITY)
            apply(os.getpid(), control)
            return _permitted(control)
        except PermissionError:
            note = "no privilege for SCHED_FIFO: the control tier is niced instead"
    control = Tier(CONTROL_NICE, rt_priority or None)
    try:
        apply(os.getpid(), control)
    except PermissionError:
        if rt_priority:
            raise ValueError(
                f"--rt-priority {rt_priority} needs root or CAP_SYS_NICE (SCHED_FIFO)"
            ) from None
    else:
        return _permitted(control, note)
    own = Tier(base)
    return Tiers(
        own,
        own,
        Tier(max(base, RECORD_NICE)),
        Tier(max(base, BACKGROUND_NICE)),
        permitted=False,
        plan=own,
        note=(
            "no privilege to raise priorities (root or CAP_SYS_NICE): "
            f"the control tier stays at nice {base}"
        ),
    )


def _permitted(control: Tier, note: str = "") -> Tiers:
    return Tiers(
        control,
        Tier(WARMUP_NICE),
        Tier(RECORD_NICE),
        Tier(BACKGROUND_NICE),
        permitted=True,
        note=note,
        plan=Tier(PLAN_NICE),
    )


def become_ready() -> str | None:
    """In a started process, as it declares itself ready: move every thread to the tier
    that ``READY_ENV`` names (set by launch.py). Returns a warning for the log when it
    could not, else None."""
    text = os.environ.get(READY_ENV)
    if not text:
        return None
    try:
        tier = Tier.decode(text)
        apply(os.getpid(), tier)
    except (ValueError, PermissionError) as exc:
        return f"warning: could not take the control tier ({exc})"
    return None


def lower_to(nice: int) -> None:
    """Put this process at ``nice`` or lower priority (always permitted; a process already
    lower stays where it is), e.g. the report in the background tier."""
    if sys.platform.startswith("linux"):
        try:
            apply(os.getpid(), Tier(max(nice, os.getpriority(os.PRIO_PROCESS, 0))))
        except PermissionError:
            pass
