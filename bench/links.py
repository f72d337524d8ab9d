"""What a link costs: round trips through the run's router over loopback TCP, loopback TLS,
and across network namespaces (veth links, as between two hosts), plain and TLS.

    python -m bench.links [--messages 2000] [--size 1000] [--out DIR]

Each case runs, side by side in one invocation, three processes as a run has them: a
router, an echo client and a measuring client, each its own Python process and Zenoh
session (the clients connect to the router, as the agents do). The measuring client puts
a ``size``-byte message on ``bench/ping`` every 5 ms; the echo client puts it back on
``bench/pong``; the round trip is two hops through the router, as a state out to an
agent and its plan back. Across namespaces the two clients are in namespaces b and c,
each behind its own veth link to this host's (the router's): every hop crosses a link.
TLS is mutual, with certificates written for the run (``common.security.certs``).
Prints p50 and p99 of the round trip and their ratio to loopback TCP; the namespace rows
need root (they are left out, saying why, elsewhere). Writes ``DIR/links.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.record import stamp

ROOT = Path(__file__).resolve().parents[1]

_SERVE = """
import json, sys, time, threading, zenoh
sys.path.insert(0, {root!r})
from common.bus.transport import make_config
from common.security.tls import Secure
what, listen, connect, certs, n, size = sys.argv[1:7]
n, size = int(n), int(size)
role = {{"router": "router", "echo": "surge", "ping": "plant"}}[what]
secure = Secure(certs, role) if certs != "-" else None
if what == "router":
    conf = make_config([listen], (), None, "router", secure)
else:
    conf = make_config((), [connect], None, "client", secure)
    conf.insert_json5("connect/timeout_ms", "20000")
with zenoh.open(conf) as s:
    if what == "router":
        print("ready", flush=True)
        sys.stdin.readline()
    elif what == "echo":
        pub = s.declare_publisher("bench/pong", express=True)
        sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload))
        print("ready", flush=True)
        sys.stdin.readline()
        sub.undeclare()
    else:
        got = threading.Event()
        back = []
        def on_pong(smp):
            back.append(time.perf_counter_ns())
            got.set()
        sub = s.declare_subscriber("bench/pong", on_pong)
        pub = s.declare_publisher("bench/ping", express=True)
        time.sleep(1.0)
        rtt = []
        payload = b"x" * size
        for i in range(n + 50):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if got.wait(1.0) and i >= 50:  # the first 50: warm-up
                rtt.append((back[-1] - t0) / 1e6)
            time.sleep(0.005)
        sub.undeclare()
        print(json.dumps({{"rtt_ms": rtt, "lost": n + 50 - len(back)}}), flush=True)
"""


def _proc(args: list, netns: str | None):
    cmd = [sys.executable, "-c", _SERVE.format(root=str(ROOT)), *args]
    if netns is not None:
        cmd = ["ip", "netns", "exec", netns, *cmd]
    return subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _ready(p, timeout: float = 30.0) -> None:
    line = p.stdout.readline()
    if line.strip() != "ready":
        raise RuntimeError(f"a bench process did not start: {line!r}")


def one_case(proto: str, certs: str | None, hosts: dict | None, n: int, size: int) -> dict:
    """Round trips of one case: ``proto`` tcp or tls, ``hosts`` (tests/netns.py) or None
    (loopback)."""
    from common.bus.transport import free_port

    port = free_port()
    c = certs or "-"
    listen = f"{proto}/{'0.0.0.0' if hosts else '127.0.0.1'}:{port}"
    at = {h: f"{proto}/{hosts['hub'][h]}:{port}" for h in "bc"} if hosts else None
    loop = f"{proto}/127.0.0.1:{port}"
    procs = []
    try:
        router = _proc(["router", listen, "-", c, "0", "0"], None)
        procs.append(router)
        _ready(router)
        echo = _proc(
            ["echo", "-", at["b"] if at else loop, c, "0", "0"], hosts["ns"]["b"] if hosts else None
        )
        procs.append(echo)
        _ready(echo)
        ping = _proc(
            ["ping", "-", at["c"] if at else loop, c, str(n), str(size)],
            hosts["ns"]["c"] if hosts else None,
        )
        procs.append(ping)
        out, _ = ping.communicate(timeout=60 + n * 0.05)
        res = json.loads(out.strip().splitlines()[-1])
    finally:
        for p in procs:
            if p.poll() is None:
                try:
                    p.stdin.write("\n")
                    p.stdin.flush()
                except OSError:
                    pass
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    rtt = np.asarray(res["rtt_ms"])
    return {
        "p50_ms": float(np.percentile(rtt, 50)),
        "p99_ms": float(np.percentile(rtt, 99)),
        "n": int(len(rtt)),
        "lost": int(res["lost"]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.links", description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=2000, help="round trips per case")
    ap.add_argument("--size", type=int, default=1000, help="bytes per message (default 1000)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-links"), help="output directory")
    args = ap.parse_args(argv)
    if args.messages < 10 or args.size < 1:
        ap.error("--messages must be at least 10 and --size positive")
    sys.path.insert(0, str(ROOT / "tests"))
    from netns import NETS, hosts, netns_available

    from common.security.certs import write_certs

    certs = tempfile.mkdtemp(prefix="dmpc-bench-certs-")
    write_certs(certs, ["rov0"], hosts=[f"{NETS[h]}.1" for h in NETS])
    rows = {}
    t0 = time.monotonic()
    for proto in ("tcp", "tls"):
        rows[f"loopback {proto}"] = one_case(proto, certs if proto == "tls" else None, None,
                                             args.messages, args.size)  # fmt: skip
    why = netns_available()
    if why is None:
        with hosts(hub="root") as h:
            for proto in ("tcp", "tls"):
                rows[f"namespaces {proto}"] = one_case(
                    proto, certs if proto == "tls" else None, h, args.messages, args.size
                )
    base = rows["loopback tcp"]
    print(f"round trip of a {args.size}-byte message, client -> router -> client and back "
          f"({args.messages} each, {time.monotonic() - t0:.0f} s)")  # fmt: skip
    print(f"{'case':16s} {'p50 ms':>8s} {'p99 ms':>8s} {'p50 ratio':>9s} {'p99 ratio':>9s} lost")
    for name, r in rows.items():
        print(f"{name:16s} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} "
              f"{r['p50_ms'] / base['p50_ms']:9.2f} {r['p99_ms'] / base['p99_ms']:9.2f} "
              f"{r['lost']}")  # fmt: skip
    if why is not None:
        print(f"(namespace rows left out: {why})")
    args.out.mkdir(parents=True, exist_ok=True)
    conditions = (
        f"a {args.size}-byte message, client -> router -> client and back, "
        f"{args.messages} round trips a case, side by side in one run"
        + (f"; namespace rows left out: {why}" if why is not None else "")
    )
    figures = {
        name: {
            **r,
            "p50_ratio": r["p50_ms"] / base["p50_ms"],
            "p99_ratio": r["p99_ms"] / base["p99_ms"],
        }
        for name, r in rows.items()
    }
    record = {**stamp("links", argv, conditions, figures), "size": args.size, "rows": rows}
    (args.out / "links.json").write_text(json.dumps(record, indent=1) + "\n")
    import shutil

    shutil.rmtree(certs, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
