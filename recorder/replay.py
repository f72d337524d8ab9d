"""``launch.py replay RUN``: a recording put back on the bus with its original timing, like
``ros2 bag play``, so that a viewer, a new recorder or any tool of one's own sees it as a
live run.

    python launch.py replay runs/<id> --connect tcp/127.0.0.1:7447 [--rate 4] [--topics GLOB]
    python launch.py replay runs/<id> --foxglove 8765       # to the Foxglove app alone

It publishes every message that came over the bus (the recorder's own derived topics,
``foxglove/*`` and ``recorder/*``, are left out: a recorder listening derives them again),
in the order they were received, each at its receive time scaled by ``--rate`` (a
recording made before the receive time moved to ``publish_time`` has it in
``log_time``), with its payload unchanged, on its topic (the key expression it came on).
It waits up to ``--wait`` for a subscriber before the first message, so that nothing is
sent into the void, and never drops a message (congestion control BLOCK). With
``--foxglove`` it also serves the replay to the Foxglove app itself (``viewer.core``, as a
run's viewer does: its own derived topics, on the run's simulated time), and serves on
after the end until Ctrl-C.
"""

from __future__ import annotations

import fnmatch
import json
import sys
import time

import zenoh

from common.bus.keys import Keys
from common.bus.transport import add_zenoh_args, config_from_args, open_session
from common.process.cli import Parser, address, positive_float
from common.recording.mcap_io import read_run

PROG = "launch.py replay"
#: its liveliness token's role while it publishes
ROLE = "replay"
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
    ap.add_argument(
        "--foxglove",
        type=address,
        metavar="[HOST:]PORT",
        help="serve the replay live to the Foxglove app on [HOST:]PORT as a run's viewer "
        "does (it waits up to --wait for a client, and serves on after the end until Ctrl-C)",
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
    sinks = [f for f, on in (("--connect", args.connect), ("--listen", args.listen)) if on]
    if not sinks and not args.foxglove:
        raise ValueError(
            "say where to publish: --connect ENDPOINT (or --listen ENDPOINT), and/or "
            "--foxglove [HOST:]PORT"
        )
    try:
        rec = read_run(args.run)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {args.run}: {exc}") from None
    patterns = [p for p in (args.topics or "").split(",") if p]
    messages = replayed(rec, patterns)
    if not messages:
        raise ValueError(f"{args.run}: no message to replay" + (" on --topics" if patterns else ""))
    view = live_view(rec, args.foxglove) if args.foxglove else None
    span = (messages[-1][1] - messages[0][1]) / 1e9
    say(
        f"{len(messages)} messages over {span:.1f} s of the recording, at {args.rate:g}x: "
        f"{span / args.rate:.1f} s" + (f"; live view on {view.url}" if view else "")
    )
    try:
        if sinks:
            with open_session(config_from_args(args)) as session:
                # while it publishes it is a process of the run: a recorder on the bus
                # records the replayed end of the run until it has left, as it does a run's
                # until its processes have (the planner's last window comes after the
                # plant's finished event)
                token = session.liveliness().declare_token(Keys(robot_of(rec)).alive(ROLE))
                try:
                    publish(session, messages, args, view)
                finally:
                    token.undeclare()
        else:
            wait_for_client(view, args.wait)
            play(messages, args.rate, lambda topic, payload: None, view)
        if view is not None:
            view.drain()  # every message served before the end is said
        say(f"done: {len(messages)} messages")
        if view is not None:
            say(f"the live view serves on {view.url} until Ctrl-C")
            serve_until_stopped()
    finally:
        if view is not None:
            view.stop()
    return 0


def robot_of(rec) -> str:
    """The robot whose run the recording is (its keys' root)."""
    return rec.metadata.get("dmpc.run", {}).get("robot", "rov0")


def say(text: str) -> None:
    print(f"[replay] {text}", file=sys.stderr, flush=True)


def live_view(rec, address: str):
    """A live view (``viewer.core.LiveView``) of the recording's robot on ``address``."""
    from common.model.plant_params import load_plant_params
    from common.process.cli import parse_address
    from viewer.core import LiveView

    run_meta = rec.metadata.get("dmpc.run", {})
    robot = robot_of(rec)
    try:  # the simulated thrusters' limits, if the run's parameter file is still there
        config = json.loads(run_meta.get("config", "{}"))
        geometry = load_plant_params(config.get("plant_params")).robot.geometry
    except (ValueError, TypeError):
        geometry = None
    host, port = parse_address(address)
    return LiveView(Keys(robot), host, port, geometry, name=f"replay of {robot}").start()


def wait_for_client(view, wait: float) -> None:
    if not view.wait_for_client(wait):
        say(f"warning: no Foxglove client after {wait:g} s")


def publish(session, messages, args, view) -> None:
    """Onto Zenoh (and the live view), after a subscriber (or a Foxglove client) or --wait."""
    block = zenoh.CongestionControl.BLOCK
    pubs = {}
    first = session.declare_publisher(messages[0][0], congestion_control=block)
    pubs[messages[0][0]] = first
    deadline = time.monotonic() + args.wait
    while not first.matching_status.matching and time.monotonic() < deadline:
        if view is not None and view.subscribed.is_set():
            view.wait_for_client(max(0.0, deadline - time.monotonic()))
            break
        time.sleep(0.05)
    if not first.matching_status.matching:
        say(f"warning: no subscriber after {args.wait:g} s")

    def put(topic: str, payload: bytes) -> None:
        pub = pubs.get(topic)
        if pub is None:
            pub = pubs[topic] = session.declare_publisher(topic, congestion_control=block)
        pub.put(payload)

    try:
        play(messages, args.rate, put, view)
    finally:
        for pub in pubs.values():
            pub.undeclare()


def play(messages, rate: float, put, view) -> None:
    """Each message at its receive time scaled by ``rate``: ``put`` on the bus, and to the
    live view; progress once a second."""
    t0, r0, shown = time.monotonic(), messages[0][1], time.monotonic()
    for i, (topic, recv_ns, payload) in enumerate(messages):
        wait = t0 + (recv_ns - r0) / 1e9 / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        put(topic, payload)
        if view is not None:
            view.enqueue(topic, payload, block=True)
        if time.monotonic() - shown >= 1.0:
            shown = time.monotonic()
            say(f"{100 * (i + 1) / len(messages):5.1f} %  {i + 1}/{len(messages)}")


def serve_until_stopped() -> None:
    """Until SIGINT or SIGTERM."""
    from common.process.lifecycle import Stop

    stop = Stop()
    with stop.handling():
        while not stop.wait(0.5):
            pass
