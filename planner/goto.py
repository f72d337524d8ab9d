"""``python launch.py goto``: send a running run's planner a new path and wait for its answer.

    python launch.py goto --connect tcp/127.0.0.1:7447 path.csv
    python launch.py goto --connect tcp/127.0.0.1:7447 --waypoints 0,0.5,1 0.5,0.5,1 --speed 0.2

A CSV has the header ``t,x,y,z``; waypoints are flown in straight legs from where the
target is, at ``--speed``. A path that starts out of reach of the target is reached by a
transfer first (``common.reference.transfer``), and its time 0 is when the transfer ends
(``--clock joined``, the default) or the request's receipt (``--clock receipt``: the
transfer then goes to where the path has got to). The answer says when the path begins.
Exit 0 when the planner accepted the path, 1 when it rejected it (its reason printed) or
did not answer, 2 on bad input.
"""

from __future__ import annotations

import threading
import time

from common.bus.intake import Intake
from common.bus.keys import Keys, check_robot
from common.bus.messages import EVENT, PATH_REQUEST, PathRequestMessage
from common.bus.transport import Inbox, add_zenoh_args, config_from_args, open_session
from common.process.cli import Parser
from common.reference.path import PathError, read_path_csv
from common.reference.transfer import CLOCKS
from common.security.tls import Secure

#: how long to wait for the planner's answer, s (it answers at the plant's next step)
ANSWER_TIMEOUT_S = 10.0


def goto_parser() -> Parser:
    ap = Parser(
        prog="launch.py goto",
        description="Send a running run's planner a new path for the rest of the run (from a "
        "t,x,y,z CSV, or waypoints at a speed) and wait for its answer.",
    )
    ap.add_argument("csv", nargs="?", help="the path: a CSV with header t,x,y,z (t from receipt)")
    ap.add_argument(
        "--waypoints",
        nargs="+",
        metavar="X,Y,Z",
        help="waypoints (m, NED), flown in straight legs from the target's position",
    )
    ap.add_argument("--speed", type=float, help="speed along the waypoints, m/s")
    ap.add_argument(
        "--clock",
        choices=CLOCKS,
        default="joined",
        help="the path's time 0: once the target has reached its start (joined, the default; "
        "by a transfer when the start is out of reach) or the request's receipt",
    )
    ap.add_argument("--robot", default="rov0", help="the robot's name (default rov0)")
    ap.add_argument("--request-id", type=int, default=None, help="the request's number")
    ap.add_argument(
        "--timeout", type=float, default=ANSWER_TIMEOUT_S, help="seconds to wait for the answer"
    )
    ap.add_argument(
        "--secure",
        metavar="DIR",
        help="a secure run: connect with DIR/operator.pem (the operator's certificate)",
    )
    add_zenoh_args(ap)
    return ap


def request_of(args) -> PathRequestMessage:
    """The request message of the command line; ValueError (one line) on bad input."""
    check_robot(args.robot)
    if (args.csv is None) == (args.waypoints is None):
        raise ValueError("give a CSV file or --waypoints (not both)")
    seq = args.request_id if args.request_id is not None else int(time.time()) % 10**9
    if args.csv is not None:
        if args.speed is not None:
            raise ValueError("--speed goes with --waypoints")
        try:
            t, xyz = read_path_csv(args.csv)
        except PathError as exc:
            raise ValueError(str(exc)) from None
        points = [[float(a), *map(float, b)] for a, b in zip(t, xyz, strict=True)]
        return PathRequestMessage(
            seq=seq, t=0.0, points=points, name=str(args.csv), clock=args.clock
        )
    if args.speed is None or not args.speed > 0:
        raise ValueError("--waypoints need a positive --speed (m/s)")
    pts = []
    for w in args.waypoints:
        try:
            xyz = [float(v) for v in w.split(",")]
        except ValueError:
            raise ValueError(f"waypoint {w!r}: expected X,Y,Z in metres") from None
        if len(xyz) != 3:
            raise ValueError(f"waypoint {w!r}: expected X,Y,Z in metres")
        pts.append(xyz)
    return PathRequestMessage(
        seq=seq, t=0.0, waypoints=pts, speed=args.speed, name="waypoints", clock=args.clock
    )


def goto(args) -> int:
    msg = request_of(args)
    keys = Keys(args.robot)
    PATH_REQUEST.encode(msg.to_dict())  # a request beyond the message's limits: one line
    answer: dict = {}
    got = threading.Event()
    inbox = Inbox()
    intake = Intake(inbox)

    def on_event(msg_: dict) -> None:
        data = msg_.get("data")
        kinds = ("path_accepted", "path_rejected")
        if msg_["kind"] in kinds and isinstance(data, dict) and data.get("request") == msg.seq:
            answer.update(msg_)
            got.set()

    secure = Secure(args.secure, "operator", args.robot) if args.secure else None
    session = open_session(config_from_args(args, secure))
    try:
        session.declare_subscriber(keys.event_any, lambda s: intake.receive(s, EVENT, on_event))
        pub = session.declare_publisher(keys.path_request)
        time.sleep(0.3)  # the subscription reaches the router before the answer can come
        pub.put(PATH_REQUEST.encode(msg.to_dict()))
        if not got.wait(args.timeout):
            print(
                f"launch.py goto: no answer from the planner of {args.robot} in {args.timeout:g} s"
            )
            return 1
    finally:
        session.close()
    print(f"[planner] {answer['text']}")
    return 0 if answer["kind"] == "path_accepted" else 1
