"""The floor of a step across processes: a DMPC step's messages with none of its work.

    python -m bench.floor [--steps 600] [--solve-us 400] [--json FILE]

runs the message pattern of one lockstep DMPC step between real processes on loopback,
clients of a Zenoh router as in a run (the project's session settings: express
publications, BLOCK, the same queues and threads), with the controllers' work taken out:

* a *plant* publishes a state (454 B) and a reference (2435 B: the sizes of a run's) and
  waits for five final plans; the step latency is from the state's publication to the
  last final plan in, as in a run's summary;
* five *agents* wait for both, optionally spin ``--solve-us`` of CPU (a subsystem solve),
  publish a round plan (2.1 KB) on ``round/<name>``, wait for their four peers' round plans
  (one exchange round: a default step that stops at round 0) and publish the final plan on
  ``plan/<name>``; with ``rounds = 0`` (a run's K = 1) they publish the final plan at once;
* optionally a *recorder* that takes every message and does nothing with it;
* one row measures a protocol this project does not use: the plant takes the round plans
  and applies the agents' stopping test itself, so that a step that stops at round 0 is
  done when the plant has the five round-0 plans (the agents still exchange them and send
  the final plans to the others): how much lower that floor is.

Each process decodes what it receives (orjson) and encodes what it sends, and nothing
else: no checks, no solver, no numpy. What it measures is the least a step of this shape
can take on this machine with Python processes and Zenoh, against which ``bench.speed``'s
step latency (parts 2, 6, 7) can be read. The rows are run one after the other, in one
run, each with its own processes and router.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from bench.cpu import _cpu_s, _line, _serve_router
from bench.cpu import _session as client_session
from common.control import registry

AGENTS = tuple(registry.SUBSYSTEM_NAMES)
SIZES = {"state": 454, "reference": 2435, "plan": 2110}
WARMUP_STEPS = 50
PREFIX = "bench/floor"


def _session(endpoint: str):
    """A client of the benchmark's router, as every process of a run is."""
    return client_session("client", endpoint, listen=False)


def _payload(kind: str, seq: int, rnd: int = 0) -> bytes:
    """A JSON message of about the size of a run's ``kind`` (its padding a list of numbers,
    as a run's are)."""
    import orjson

    body = {"seq": seq, "round": rnd, "stamp_ns": time.time_ns()}
    n = max(0, (SIZES[kind] - 60) // 10)
    body["x"] = [0.123456 + i for i in range(n)]
    return orjson.dumps(body)


class _Box:
    """What a child has received (key -> decoded message), waited on by its main thread."""

    def __init__(self):
        self.got: dict = {}
        self.cond = threading.Condition()

    def put(self, key, msg) -> None:
        with self.cond:
            self.got[key] = msg
            self.cond.notify_all()

    def wait(self, keys, timeout: float = 30.0) -> bool:
        end = time.monotonic() + timeout
        with self.cond:
            while not all(k in self.got for k in keys):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True

    def drop_before(self, seq: int) -> None:
        with self.cond:
            for k in [k for k in self.got if k[1] < seq]:
                del self.got[k]


def _subscribe(session, key: str, on_msg):
    import orjson
    import zenoh

    def cb(sample):
        on_msg(str(sample.key_expr), orjson.loads(sample.payload.to_bytes()))

    return session.declare_subscriber(key, zenoh.handlers.Callback(cb, indirect=True))


def _publisher(session, key: str):
    import zenoh

    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )


def _spin(us: float) -> None:
    end = time.perf_counter() + us / 1e6
    while time.perf_counter() < end:
        pass


def _serve_agent(endpoint: str, name: str, steps: int, rounds: int, solve_us: float) -> None:
    box = _Box()
    peers = [a for a in AGENTS if a != name]

    def on_msg(key: str, msg: dict) -> None:
        kind = key.split("/")[2]
        who = key.split("/")[3] if kind == "round" else ""
        box.put((kind, msg["seq"], who), msg)

    with _session(endpoint) as session:
        subs = [
            _subscribe(session, f"{PREFIX}/state", on_msg),
            _subscribe(session, f"{PREFIX}/reference", on_msg),
            _subscribe(session, f"{PREFIX}/round/*", on_msg),
        ]
        rnd_pub = _publisher(session, f"{PREFIX}/round/{name}")
        plan_pub = _publisher(session, f"{PREFIX}/plan/{name}")
        print("ready", flush=True)
        cpu0 = None
        try:
            for k in range(steps):
                if not box.wait([("state", k, ""), ("reference", k, "")]):
                    break
                if k == WARMUP_STEPS:
                    cpu0 = _cpu_s()
                _spin(solve_us)
                if rounds:
                    rnd_pub.put(_payload("plan", k))
                    if not box.wait([("round", k, p) for p in peers]):
                        break
                plan_pub.put(_payload("plan", k))
                box.drop_before(k)
            measured = steps - WARMUP_STEPS
            cpu = (_cpu_s() - cpu0) / measured if cpu0 is not None else None
            print(json.dumps({"cpu_ms_per_step": cpu and cpu * 1e3}), flush=True)
            time.sleep(0.3)
        finally:
            for s in subs:
                s.undeclare()


def _serve_recorder(endpoint: str) -> None:
    import orjson
    import zenoh

    count = [0]
    marks: dict = {}

    def cb(sample):
        orjson.loads(sample.payload.to_bytes())
        count[0] += 1

    with _session(endpoint) as session:
        sub = session.declare_subscriber(f"{PREFIX}/**", zenoh.handlers.Callback(cb))
        try:
            print("ready", flush=True)
            for line in sys.stdin:
                word = line.strip()
                if word in ("start", "stop"):
                    marks[word] = (_cpu_s(), count[0])
                if word == "stop":
                    print(json.dumps({"marks": marks}), flush=True)
                    return
        finally:
            sub.undeclare()


def _serve_plant(endpoint: str, steps: int, takes: str = "plan") -> None:
    """``takes``: the plans it waits for, ``plan`` (final) or ``round``."""
    box = _Box()

    def on_msg(key: str, msg: dict) -> None:
        box.put(("plan", msg["seq"], key.split("/")[3]), msg)

    with _session(endpoint) as session:
        sub = _subscribe(session, f"{PREFIX}/{takes}/*", on_msg)
        state_pub = _publisher(session, f"{PREFIX}/state")
        ref_pub = _publisher(session, f"{PREFIX}/reference")
        print("ready", flush=True)
        sys.stdin.readline()  # 'go': every agent is subscribed
        lat, cpu0, t0 = [], None, None
        try:
            for k in range(steps):
                if k == WARMUP_STEPS:
                    cpu0, t0 = _cpu_s(), time.perf_counter()
                    print("warm", flush=True)
                sent = time.perf_counter_ns()
                state_pub.put(_payload("state", k))
                ref_pub.put(_payload("reference", k))
                if not box.wait([("plan", k, a) for a in AGENTS]):
                    break
                lat.append((time.perf_counter_ns() - sent) / 1e6)
                box.drop_before(k)
            measured = steps - WARMUP_STEPS
            out = {
                "latency_ms": lat[WARMUP_STEPS:],
                "cpu_ms_per_step": (_cpu_s() - cpu0) * 1e3 / measured if cpu0 else None,
                "wall_ms_per_step": (time.perf_counter() - t0) * 1e3 / measured if t0 else None,
            }
            print(json.dumps(out), flush=True)
            time.sleep(0.3)
        finally:
            sub.undeclare()


def run_pattern(
    steps: int = 600,
    rounds: int = 1,
    solve_us: float = 0.0,
    recorder: bool = False,
    plant_takes: str = "plan",
) -> dict:
    """One configuration: its processes started, the steps run, everything stopped. Step
    latency percentiles and CPU per step of each process (ms). ``plant_takes``: ``plan``
    (the final plans, as in a run) or ``round`` (the round plans)."""
    from common.bus.transport import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, "-m", "bench.floor"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    kw = dict(cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["router"] = subprocess.Popen([*me, "_router", endpoint], **kw)
        _expect(procs["router"], "ready")
        if recorder:
            procs["recorder"] = subprocess.Popen([*me, "_recorder", endpoint], **kw)
        for a in AGENTS:
            argv = [*me, "_agent", endpoint, a, str(steps), str(rounds), str(solve_us)]
            procs[a] = subprocess.Popen(argv, **kw)
        argv = [*me, "_plant", endpoint, str(steps), plant_takes]
        procs["plant"] = subprocess.Popen(argv, **kw)
        for p in procs.values():
            if p is not procs["router"]:
                _expect(p, "ready")
        time.sleep(1.0)  # every subscription reaches the router
        _say(procs["plant"], "go")
        _expect(procs["plant"], "warm", timeout=120)
        _say(procs["router"], "start")
        if recorder:
            _say(procs["recorder"], "start")
        got = json.loads(_line(procs["plant"], 600))
        _say(procs["router"], "stop")
        if recorder:
            _say(procs["recorder"], "stop")
        cpu = {"plant": got["cpu_ms_per_step"]}
        for a in AGENTS:
            cpu[a] = json.loads(_line(procs[a], 60))["cpu_ms_per_step"]
        measured = steps - WARMUP_STEPS
        cpu["router"] = json.loads(_line(procs["router"], 60))["cpu_s"] * 1e3 / measured
        if recorder:
            marks = json.loads(_line(procs["recorder"], 60))["marks"]
            cpu["recorder"] = (marks["stop"][0] - marks["start"][0]) * 1e3 / measured
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()
    lat = np.asarray(got["latency_ms"])
    if len(lat) < measured:
        raise RuntimeError(f"bench.floor: only {len(lat)} of {measured} steps completed")
    return {
        "rounds": rounds,
        "solve_us": solve_us,
        "recorder": recorder,
        "plant_takes": plant_takes,
        "steps": int(len(lat)),
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "wall_ms_per_step": got["wall_ms_per_step"],
        "cpu_ms_per_step": cpu,
        "cpu_total_ms_per_step": float(sum(v for v in cpu.values() if v is not None)),
    }


def _say(proc: subprocess.Popen, word: str) -> None:
    proc.stdin.write(word + "\n")
    proc.stdin.flush()


def _expect(proc: subprocess.Popen, word: str, timeout: float = 60.0) -> None:
    line = _line(proc, timeout).strip()
    if line != word:
        raise RuntimeError(f"bench.floor: {proc.args[3]} said {line[:80]!r}, not {word!r}")


#: the rows of the benchmark: (label, rounds, solve spin, recorder, what the plant takes)
ROWS = (
    ("K = 1 pattern: state -> final plan", 0, False, False, "plan"),
    ("default pattern: state -> round 0 -> final plan", 1, False, False, "plan"),
    ("default pattern + the solves' CPU", 1, True, False, "plan"),
    ("not built: the plant takes round 0's plans (+ solves, recorder)", 1, True, True, "round"),
    ("default pattern + the solves' CPU + a recorder", 1, True, True, "plan"),
)


def measure(steps: int, solve_us: float, progress=None) -> list[dict]:
    """Every row of ``ROWS``, one after the other."""
    out = []
    for i, (label, rounds, spin, rec, takes) in enumerate(ROWS):
        if progress:
            progress(i, len(ROWS), label)
        r = run_pattern(steps, rounds, solve_us if spin else 0.0, rec, takes)
        out.append({"case": label, **r})
    return out


def describe(rows: list[dict]) -> list[str]:
    lines = []
    for r in rows:
        cpu = r["cpu_ms_per_step"]
        agents = np.mean([cpu[a] for a in AGENTS])
        lines.append(
            f"{r['case']:<64s} p50 {r['p50_ms']:6.2f} ms  p99 {r['p99_ms']:6.2f} ms  "
            f"CPU {r['cpu_total_ms_per_step']:5.2f} ms a step (agent {agents:.2f}, plant "
            f"{cpu['plant']:.2f}, router {cpu['router']:.2f}"
            + (f", recorder {cpu['recorder']:.2f}" if "recorder" in cpu else "")
            + f"); {r['steps']} steps"
        )
    return lines


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0].startswith("_"):
        role, rest = argv[0], argv[1:]
        if role == "_router":
            _serve_router(rest[0])
        elif role == "_agent":
            _serve_agent(rest[0], rest[1], int(rest[2]), int(rest[3]), float(rest[4]))
        elif role == "_plant":
            _serve_plant(rest[0], int(rest[1]), *rest[2:3])
        elif role == "_recorder":
            _serve_recorder(rest[0])
        return 0
    ap = argparse.ArgumentParser(
        prog="python -m bench.floor",
        description=(
            "The floor of a DMPC step across processes: its message pattern between a "
            "plant, five agents (and a recorder) over a Zenoh router, with no control work."
        ),
    )
    ap.add_argument("--steps", type=int, default=600, help="steps per row (default 600)")
    ap.add_argument(
        "--solve-us",
        type=float,
        default=400.0,
        help="CPU an agent spins per step in the rows 'with the solves' CPU' (default 400, "
        "about a compiled subsystem solve here; bench.speed part 1)",
    )
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    a = ap.parse_args(argv)
    if a.steps < WARMUP_STEPS + 10:
        ap.error(f"--steps must be at least {WARMUP_STEPS + 10}")
    if not 0 <= a.solve_us <= 1e6:
        ap.error("--solve-us must be between 0 and 1e6")

    def progress(i, n, label):
        print(f"[{i + 1}/{n}] {label} ...", file=sys.stderr, flush=True)

    try:
        rows = measure(a.steps, a.solve_us, progress)
    except (RuntimeError, ValueError) as exc:  # a process that did not answer, a port taken
        print(f"python -m bench.floor: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # its processes are stopped by run_pattern
        print("python -m bench.floor: interrupted", file=sys.stderr)
        return 130
    for line in describe(rows):
        print(line)
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
