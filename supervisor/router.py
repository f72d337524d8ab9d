"""A fleet's Zenoh router on its own, for several robots' runs on one network.

    python launch.py router --listen tls/0.0.0.0:7447 --secure DIR --robot rov0 --robot rov1
    python launch.py --router tls/<host>:7447 --secure DIR --robot rov1 ...   # each run

Each run's launch.py and processes connect to it as clients (``--router``). With
``--secure`` every link is mutual TLS with the router's certificate (``DIR/router.pem``),
and its access rules (``common.security.access``) cover the robots given: each robot's
roles publish and read only under their own ``dmpc/<robot>/``. Runs until Ctrl-C or
SIGTERM; a refused connection is a line in its log.
"""

from __future__ import annotations

from common.bus.keys import check_robot
from common.bus.transport import check_endpoint, make_config, open_session
from common.process.cli import Parser
from common.process.lifecycle import Stop, log, native_stdout_to_stderr

ROLE = "router"


def router_parser() -> Parser:
    ap = Parser(
        prog="launch.py router",
        description="Run a fleet's Zenoh router alone: several robots' runs ('launch.py "
        "--router ENDPOINT') share it.",
    )
    ap.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447, or tls/... with "
        "--secure)",
    )
    ap.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="NAME",
        help="a robot whose roles the access rules admit (repeatable; default rov0)",
    )
    ap.add_argument("--secure", metavar="DIR", help="mutual TLS and access rules (DIR/router.pem)")
    ap.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 file, applied first")
    return ap


def router(args) -> int:

    import zenoh

    from common.security.access import access_control
    from common.security.tls import Secure, check_secure_endpoints, router_hosts

    robots = [check_robot(r) for r in (args.robot or ["rov0"])]
    listen = args.listen or [f"{'tls' if args.secure else 'tcp'}/127.0.0.1:7447"]
    for ep in listen:
        check_endpoint(ep)
    secure = Secure(args.secure, ROLE, robots[0]) if args.secure else None
    if secure:  # its certificate names every host it listens on, before it opens
        check_secure_endpoints(listen)
        secure.check(router_hosts(listen))
    access = access_control(robots) if secure else None
    conf = make_config(listen, (), args.zenoh_config, "router", secure, access)
    if secure:
        native_stdout_to_stderr()
        zenoh.init_log_from_env_or("warn")
    stop = Stop()
    with stop.handling(), open_session(conf):
        rules = f"access rules for {', '.join(robots)}" if secure else "open (no --secure)"
        log(ROLE, f"listening on {', '.join(listen)}; {rules}")
        while not stop.wait(0.5):
            pass
    log(ROLE, f"stopped on {stop.signal_name}")
    return 0
