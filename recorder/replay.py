"""``launch.py replay RUN``: a recording put back on the bus with its original timing, like
``ros2 bag play``, so that a viewer, a new recorder or any tool of one's own sees it as a
live run.

    python launch.py replay runs/<id> --connect tcp/127.0.0.1:7447 [--rate 4] [--topics GLOB]

It publishes every message that came over the bus (the recorder's own derived topics,
``foxglove/*`` and ``recorder/*``, are left out: a recorder listening derives them again),
in the order they were received, each at its receive time scaled by ``--rate`` (a
recording made before the receive time moved to ``publish_time`` has it in
``log_time``), with its payload unchanged, on its topic (the key expression it came on).
It waits up to ``--wait`` for a subscriber before the first message, so that nothing is
sent into the void, and never drops a message (congestion control BLOCK).
"""

from __future__ import annotations

import fnmatch
import sys
import time

import zenoh

from common.bus.transport import add_zenoh_args, config_from_args, open_session
from common.process.cli import Parser, positive_float
from common.recording.mcap_io import read_run

PROG = "launch.py replay"
#: topics that the recorder writes itself (derived, or its own records), never replayed
RECORDER_TOPICS = ("/foxglove/", "/recorder/")


def replay_parser() -> Parser:
    ap = Parser(
        prog=PROG,
        description="Publish a recording back onto Zenoh with its original timing (scaled "
        "by --rate): a viewer, a new recorder or your own tools see it as a live run.",
    )
    ap.add_argument("run", metavar="RUN", help="a run directory or one of its .mcap files")
    ap.add_argument(
        "--rate",
        type=positive_float,
        default=1.0,
        help="playback speed: 2 plays twice as fast (default 1)",
    )
    ap.add_argument(
        "--topics",
        metavar="GLOB[,GLOB...]",
        help="replay only the topics that match one of these patterns, e.g. "
        "'dmpc/rov0/state,dmpc/rov0/plan/*' (default: every topic of the bus)",
    )
    ap.add_argument(
        "--wait",
        type=positive_float,
        default=10.0,
        help="how long to wait for a subscriber before the first message (s, default 10)",
    )
    add_zenoh_args(ap, mode_default="client")
    return ap


def replayed(rec, patterns) -> list:
    """(topic, receive time ns, payload) of the messages to replay, in the order received."""
    simulated = rec.metadata.get("dmpc.run", {}).get("log_time") == "simulated"
    out = []
    for e in rec.entries:
        if any(part in e.topic for part in RECORDER_TOPICS):
            continue
        if patterns and not any(fnmatch.fnmatchcase(e.topic, p) for p in patterns):
            continue
        out.append((e.topic, e.publish_time if simulated else e.log_time, e.raw))
    return out


def replay(args) -> int:
    if not args.connect and not args.listen:
        raise ValueError("say where to publish: --connect ENDPOINT (or --listen ENDPOINT)")
    try:
        rec = read_run(args.run)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {args.run}: {exc}") from None
    patterns = [p for p in (args.topics or "").split(",") if p]
    messages = replayed(rec, patterns)
    if not messages:
        raise ValueError(f"{args.run}: no message to replay" + (" on --topics" if patterns else ""))
    span = (messages[-1][1] - messages[0][1]) / 1e9
    print(
        f"[replay] {len(messages)} messages over {span:.1f} s of the recording, at "
        f"{args.rate:g}x: {span / args.rate:.1f} s",
        file=sys.stderr,
        flush=True,
    )
    block = zenoh.CongestionControl.BLOCK
    with open_session(config_from_args(args)) as session:
        pubs = {}
        first = session.declare_publisher(messages[0][0], congestion_control=block)
        pubs[messages[0][0]] = first
        deadline = time.monotonic() + args.wait
        while not first.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        if not first.matching_status.matching:
            print(f"[replay] warning: no subscriber after {args.wait:g} s", file=sys.stderr)
        t0, r0, shown = time.monotonic(), messages[0][1], time.monotonic()
        try:
            for i, (topic, recv_ns, payload) in enumerate(messages):
                wait = t0 + (recv_ns - r0) / 1e9 / args.rate - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                pub = pubs.get(topic)
                if pub is None:
                    pub = pubs[topic] = session.declare_publisher(topic, congestion_control=block)
                pub.put(payload)
                if time.monotonic() - shown >= 1.0:  # progress, once a second
                    shown = time.monotonic()
                    pct = 100 * (i + 1) / len(messages)
                    print(f"[replay] {pct:5.1f} %  {i + 1}/{len(messages)}", file=sys.stderr)
        finally:
            for pub in pubs.values():
                pub.undeclare()
    print(f"[replay] done: {len(messages)} messages", file=sys.stderr)
    return 0
