"""Where the CPU of a run goes: each process's CPU per step, and Zenoh's cost per message.

    python -m bench.cpu [--messages 2000] [--rate 1000] [--size 2000]

prints the CPU that one message costs its publisher, the router and a subscriber, each a
separate Python process on loopback (as in a run: clients of a router); the subscriber
twice, its callback in a Python thread of its own (Zenoh's default) and in Zenoh's
network thread (``in_order``). ``bench.speed``
uses ``CpuSampler`` and ``cpu_per_step`` on its launch run (part 7) to say how much CPU a
DMPC step costs each process and what that implies for the step latency on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time

from common.control import registry

CLK_TCK = os.sysconf("SC_CLK_TCK")
#: the subsystem whose solve is the speed reference (heave: the second input, Z)
REFERENCE_SUBSYSTEM = registry.SUBSYSTEM_NAMES[1]
ROLES = ("plant", "planner", "estimator", *registry.NAMES, "recorder")


# -- how fast this machine is today ---------------------------------------------------------


def speed_reference(repeats: int = 300) -> dict:
    """A CPU-speed reference to read every other figure against: the same fixed work timed
    the same way on any machine or day, so that a reader can scale a figure measured
    elsewhere (a machine half as fast doubles both).

    * ``solve_ms``: one fixed compiled subsystem solve (heave, the default settings, from
      rest at the start of the helix, its own previous solution as the warm start: the
      same iterations every time), median of ``repeats``;
    * ``python_ms``: a fixed pure-Python loop (10^5 additions), median of 31: the
      interpreter's speed, which bounds the processes' message handling.
    Also the 1-minute load average when it was measured."""
    import numpy as np

    from agents.core import RefWindow, SubsystemAgent
    from common.control.settings import MPCSettings
    from common.model.params import INITIAL_STATE, RobotParams

    settings = MPCSettings()
    agent = SubsystemAgent(REFERENCE_SUBSYSTEM, RobotParams(), settings)
    x0 = np.asarray(INITIAL_STATE, dtype=float)
    N = settings.horizon
    x_ref = np.tile(x0, (N + 1, 1))
    x_ref[:, 2] += np.linspace(0.0, 0.05, N + 1)  # a small dive: a problem with work in it
    window = RefWindow(x_ref, np.zeros((N, 5)))
    for _ in range(20):  # the compiled code loaded, the warm start settled
        agent.plan(1, 0, x0, window, {})
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        agent.plan(1, 0, x0, window, {})
        times.append((time.perf_counter() - t0) * 1e3)
    loops = []
    for _ in range(31):
        t0 = time.perf_counter()
        acc = 0
        for i in range(100_000):
            acc += i
        loops.append((time.perf_counter() - t0) * 1e3)
    try:
        load = round(os.getloadavg()[0], 2)
    except OSError:
        load = None
    return {
        "solve_ms": float(np.median(times)),
        "python_ms": float(np.median(loops)),
        "load_1min": load,
    }


def describe_reference(ref: dict) -> str:
    """One line for the top of a benchmark's output."""
    return (
        "**CPU-speed reference** (to scale these figures to another machine or day): "
        f"a fixed compiled heave solve {ref['solve_ms']:.3f} ms, a fixed Python loop "
        f"{ref['python_ms']:.2f} ms (medians; 1-min load {ref['load_1min']})"
    )


# -- per-process CPU of a run ---------------------------------------------------------------


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds used: user + system) of a live process, or None."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            text = fh.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / CLK_TCK


def role_of(pid: int) -> str | None:
    """The role a run's process names on its command line (docs/contract.md), 'launch' for
    launch.py (which also runs the Zenoh router), None for anything else."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = fh.read().decode(errors="replace").split("\0")
    except OSError:
        return None
    if any(a.endswith("launch.py") for a in argv):
        return "launch"
    return next((a for a in argv if a in ROLES), None)


def process_tree(root: int) -> list[int]:
    """root and every live descendant of it."""
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            st = _stat(int(name))
            if st is not None:
                parent[int(name)] = st[0]
    tree, frontier = [root], [root]
    while frontier:
        frontier = [p for p, pp in parent.items() if pp in frontier]
        tree += frontier
    return tree


class CpuSampler(threading.Thread):
    """Samples, every ``interval`` s, the CPU seconds used so far by each role of the
    process tree under ``root``: ``samples`` is a list of (time_ns, {role: seconds})."""

    def __init__(self, root: int, interval: float = 0.1):
        super().__init__(daemon=True, name="cpu-sampler")
        self.root, self.interval = root, interval
        self.samples: list[tuple[int, dict]] = []
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.interval):
            now, used = time.time_ns(), {}
            for pid in process_tree(self.root):
                role, st = role_of(pid), _stat(pid)
                if role is not None and st is not None:
                    used[role] = used.get(role, 0.0) + st[1]
            if used:
                self.samples.append((now, used))

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)


def cpu_per_step(
    samples: list[tuple[int, dict]], state_stamps_ns: list[int], skip: float = 0.2
) -> dict | None:
    """CPU milliseconds per step of each role over the middle of the stepping phase (the
    first and last ``skip`` of it left out: start-up and the final flush), from the
    sampler's samples and the ``stamp_ns`` of the recorded states."""
    stamps = sorted(state_stamps_ns)
    if len(stamps) < 10 or len(samples) < 3:
        return None
    span = stamps[-1] - stamps[0]
    lo, hi = stamps[0] + skip * span, stamps[-1] - skip * span
    inside = [s for s in samples if lo <= s[0] <= hi]
    if len(inside) < 2:
        return None
    (ta, a), (tb, b) = inside[0], inside[-1]
    steps = sum(1 for s in stamps if ta <= s < tb)
    if steps == 0:
        return None
    per_role = {r: (b[r] - a[r]) * 1e3 / steps for r in b if r in a}
    return {
        "window_s": (tb - ta) / 1e9,
        "steps": steps,
        "ms_per_step": dict(sorted(per_role.items(), key=lambda kv: -kv[1])),
        "total_ms_per_step": sum(per_role.values()),
        "wall_ms_per_step": (tb - ta) / 1e6 / steps,
    }


# -- Zenoh's CPU per message ----------------------------------------------------------------


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _session(mode: str, endpoint: str, listen: bool):
    from common.bus.transport import make_config, open_session

    conf = make_config(
        listen=[endpoint] if listen else (), connect=() if listen else [endpoint], mode=mode
    )
    return open_session(conf)


def _serve_router(endpoint: str) -> None:
    """Child: a router; 'start' on stdin starts the CPU count, 'stop' prints it."""
    with _session("router", endpoint, listen=True):
        print("ready", flush=True)
        start = None
        for line in sys.stdin:
            if line.strip() == "start":
                start = _cpu_s()
            elif line.strip() == "stop":
                print(json.dumps({"cpu_s": _cpu_s() - (start or 0.0)}), flush=True)
                return


def _serve_subscriber(endpoint: str, n: int, in_order: bool = False) -> None:
    """Child: receives n messages (payload copied out, as a run's callbacks do); prints the
    CPU from the first to the last. ``in_order``: the callback in Zenoh's network thread
    (``common.bus.node.Node.subscribe``), not in a Python thread of its own."""
    import zenoh

    done, count, first = threading.Event(), [0], [0.0]

    def on_sample(sample):
        sample.payload.to_bytes()
        if count[0] == 0:
            first[0] = _cpu_s()
        count[0] += 1
        if count[0] == n:
            done.set()

    with _session("client", endpoint, listen=False) as session:
        handler = zenoh.handlers.Callback(on_sample, indirect=not in_order)
        sub = session.declare_subscriber("bench/cpu", handler)
        try:
            print("ready", flush=True)
            ok = done.wait(120)
            print(
                json.dumps({"cpu_s": _cpu_s() - first[0], "received": count[0], "complete": ok}),
                flush=True,
            )
        finally:
            sub.undeclare()
    del zenoh


def _serve_publisher(endpoint: str, n: int, rate: float, size: int) -> None:
    """Child: publishes n messages of size bytes at rate Hz (as a run: BLOCK, express);
    prints the CPU of the puts: the same paced loop without puts subtracted, the lesser
    of that loop's CPU before and after (before, the session's start-up threads may still
    be busy: on a loaded machine that made the difference negative)."""
    import zenoh

    period, payload = 1.0 / rate, b"x" * size

    def paced(put) -> float:
        c0, t_next = _cpu_s(), time.perf_counter()
        for _ in range(n):
            put()
            t_next += period
            time.sleep(max(0.0, t_next - time.perf_counter()))
        return _cpu_s() - c0

    with _session("client", endpoint, listen=False) as session:
        pub = session.declare_publisher(
            "bench/cpu", congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        try:
            idle = paced(lambda: None)
            print("ready", flush=True)
            sys.stdin.readline()  # 'go'
            busy = paced(lambda: pub.put(payload))
            idle = min(idle, paced(lambda: None))
            print(json.dumps({"cpu_s": busy - idle}), flush=True)
            time.sleep(0.3)  # let the last messages leave before the session closes
        finally:
            pub.undeclare()


def message_cost(
    n: int = 2000, rate: float = 1000.0, size: int = 2000, timeout: float = 120.0
) -> dict:
    """CPU microseconds per message of a publisher, the router and two subscribers (one
    whose callback runs in a Python thread of its own, Zenoh's default, and one whose
    callback runs in the network thread: ``in_order``), four processes on loopback, n
    messages of ``size`` bytes at ``rate`` Hz."""
    from common.bus.transport import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, "-m", "bench.cpu"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    kw = dict(cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    procs = []
    try:
        router = subprocess.Popen([*me, "_router", endpoint], **kw)
        procs.append(router)
        _expect_ready(router, timeout)
        sub = subprocess.Popen([*me, "_sub", endpoint, str(n)], **kw)
        procs.append(sub)
        direct = subprocess.Popen([*me, "_sub", endpoint, str(n), "in_order"], **kw)
        procs.append(direct)
        pub = subprocess.Popen([*me, "_pub", endpoint, str(n), str(rate), str(size)], **kw)
        procs.append(pub)
        _expect_ready(sub, timeout)
        _expect_ready(direct, timeout)
        _expect_ready(pub, timeout)
        time.sleep(0.5)  # the subscription reaches the router
        router.stdin.write("start\n")
        router.stdin.flush()
        pub.stdin.write("go\n")
        pub.stdin.flush()
        got_sub = json.loads(_line(sub, timeout))
        got_direct = json.loads(_line(direct, timeout))
        router.stdin.write("stop\n")  # every message through: the router's part is done
        router.stdin.flush()
        got_router = json.loads(_line(router, timeout))
        got_pub = json.loads(_line(pub, timeout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
    us = lambda s: s * 1e6 / n  # noqa: E731
    return {
        "messages": n,
        "rate_hz": rate,
        "size_bytes": size,
        "received": min(got_sub["received"], got_direct["received"]),
        "publisher_us": us(got_pub["cpu_s"]),
        "router_us": us(got_router["cpu_s"]),
        "subscriber_us": us(got_sub["cpu_s"]),
        "subscriber_in_order_us": us(got_direct["cpu_s"]),
    }


def _line(proc: subprocess.Popen, timeout: float) -> str:
    """The next line of a benchmark's child (``python -m bench.X ROLE ...``), or a one-line
    RuntimeError naming it when none comes within ``timeout`` s."""
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not result or not result[0]:
        raise RuntimeError(
            f"{proc.args[2]}: {proc.args[3]} process gave no answer within {timeout:g} s"
        )
    return result[0]


def _expect_ready(proc: subprocess.Popen, timeout: float) -> None:
    if _line(proc, timeout).strip() != "ready":
        raise RuntimeError(f"bench.cpu: {proc.args[3]} process did not start")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_router":
        _serve_router(argv[1])
        return 0
    if argv and argv[0] == "_sub":
        _serve_subscriber(argv[1], int(argv[2]), argv[3:] == ["in_order"])
        return 0
    if argv and argv[0] == "_pub":
        _serve_publisher(argv[1], int(argv[2]), float(argv[3]), int(argv[4]))
        return 0
    ap = argparse.ArgumentParser(
        prog="python -m bench.cpu",
        description=(
            "Zenoh's CPU per message: publisher, router and two subscribers, "
            "four processes on loopback."
        ),
    )
    ap.add_argument("--messages", type=int, default=2000, help="messages to send (default 2000)")
    ap.add_argument("--rate", type=float, default=1000.0, help="messages per second (default 1000)")
    ap.add_argument(
        "--size", type=int, default=2000, help="payload bytes (default 2000, about a plan message)"
    )
    a = ap.parse_args(argv)
    if a.messages < 10 or a.rate <= 0 or a.size < 1:
        ap.error("--messages must be >= 10, --rate > 0 and --size >= 1")
    r = message_cost(a.messages, a.rate, a.size)
    print(
        f"{r['messages']} messages of {r['size_bytes']} B at {r['rate_hz']:g} Hz "
        f"({r['received']} received)"
    )
    for k, what in (
        ("publisher", "publisher"),
        ("router", "router"),
        ("subscriber", "subscriber (callback in a thread of its own)"),
        ("subscriber_in_order", "subscriber (callback in the network thread)"),
    ):
        print(f"  {r[k + '_us']:6.1f} us of CPU per message: {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
