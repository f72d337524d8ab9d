"""Roles of a run on this host, supervised here.

    python launch.py --remote pitch,yaw --listen tls/0.0.0.0:7447 --secure certs ...  # host A
    python launch.py join --roles pitch,yaw --connect tls/<host A>:7447 --secure certs  # host B

``join`` waits for the run's settings (launch.py publishes them on ``run`` every second),
starts the given roles' processes with them, connected to the run's router, and
supervises them as launch.py does its own: a process that dies or hangs (its heartbeat,
its lease) is restarted (``--restarts`` of the run), a restarted one not ready in time
fails, each restart is an ``event`` of the run (source ``supervisor``). Their logs are in
``--out``/logs. It ends when the run does (the plant's end, or launch.py's last ``run``
message), or on Ctrl-C, stopping every process it started.
"""

from __future__ import annotations

import datetime as _dt
import threading
import time
from pathlib import Path

from common.bus.intake import Intake, ends_run
from common.bus.keys import check_robot
from common.bus.messages import EVENT, RUN, STATE
from common.bus.node import congestion_for
from common.bus.transport import Inbox, add_zenoh_args, check_endpoint, make_config
from common.config import FIELDS, RunConfig
from common.config import RUN as RUN_SCOPE
from common.control.registry import SUBSYSTEM_NAMES
from common.process import priority
from common.process.cli import Parser, positive_float
from common.process.lifecycle import log, node_process

from .procs import StartError, Supervisor
from .restart import LEASE_S, Restarter
from .run import exit_code
from .specs import process_specs

ROLE = "supervisor"
#: the run is taken as gone when no ``run`` message came for this long, s
RUN_SILENT_S = 30.0
#: the run is out of reach when nothing of it (its run message every second, its states)
#: came for this long, s
OUT_OF_REACH_S = 2.5
#: after the run's end, how long its roles have to end on their own before they are told, s
OWN_END_S = 10.0


def join_parser() -> Parser:
    ap = Parser(
        prog="launch.py join",
        description="Run and supervise some roles of a run started elsewhere with "
        "'launch.py --remote ROLE,...': the run's settings come from the run itself.",
    )
    ap.add_argument(
        "--roles", required=True, metavar="ROLE[,ROLE...]", help="the roles to run here"
    )
    ap.add_argument("--robot", default="rov0", help="the run's robot (default rov0)")
    ap.add_argument(
        "--secure", metavar="DIR", help="a secure run: this host's certificates (and ca.pem)"
    )
    ap.add_argument("--out", metavar="DIR", help="logs here (default runs/join-<timestamp>)")
    ap.add_argument(
        "--timeout",
        type=positive_float,
        default=120.0,
        help="seconds to wait for the run's settings (default 120)",
    )
    add_zenoh_args(ap)
    return ap


def run_config(config: dict, secure: str | None) -> RunConfig:
    """The run's settings from its ``run`` message, with this host's certificates."""
    import os

    names = {f.name for f in FIELDS if f.metadata["scope"] == RUN_SCOPE}
    kw = {k: v for k, v in config.items() if k in names}
    if kw.get("secure") and not secure:
        raise ValueError("the run is secure (--secure there): give --secure DIR here too")
    kw["secure"] = os.path.abspath(secure) if secure else None
    try:
        return RunConfig(**kw).validate()
    except TypeError as exc:
        raise ValueError(f"the run's settings do not fit this version: {exc}") from None


class Joined:
    """What ``join`` hears of the run: its settings, and its end."""

    def __init__(self, node):
        self.settings: dict | None = None
        self.seq = 0  #: the newest step seen (for the restart events)
        self.last = time.monotonic()  #: when the newest run message came
        self.heard = self.last  #: when anything of the run (run, state) came
        self.ended = threading.Event()
        self.got = threading.Event()
        self.intake = Intake(Inbox(), None, node)
        node.subscribe(node.keys.run, lambda s: self.intake.receive(s, RUN, self._run))
        node.subscribe(node.keys.event_any, lambda s: self.intake.receive(s, EVENT, self._event))
        node.subscribe(node.keys.state, lambda s: self.intake.receive(s, STATE, self._state))

    def _state(self, msg: dict) -> None:
        self.seq = max(self.seq, msg["seq"])
        self.heard = time.monotonic()

    def _run(self, msg: dict) -> None:
        self.last = self.heard = time.monotonic()
        if self.settings is None:
            self.settings = msg
            self.got.set()
        if msg["ends"]:
            self.ended.set()

    def _event(self, msg: dict) -> None:
        if ends_run(msg):
            self.ended.set()


def watch_roles(node, sup, restarter, joined, roles, specs, cfg, stop) -> str | None:
    """Start the processes of ``roles`` (``specs``) and supervise them until the run ends
    or Ctrl-C; the one-line error that ends them early, or None."""
    for spec in specs:
        sup.start(spec)
    logs = sup.out_dir / "logs"
    log(ROLE, f"joined the run of {cfg.robot} with {', '.join(roles)}; logs in {logs}")
    missing = node.wait_alive(
        set(roles), cfg.startup_timeout, lambda: bool(stop) or bool(sup.failed())
    )
    for r, c in sup.failed():
        if c != 0:
            tail = sup.tail(r) or "no output"
            return f"{r} exited with code {c} before it was ready: {tail}"
    if missing and not stop:
        tails = [f"{r}: {sup.tail(r)}" for r in sorted(missing) if sup.tail(r)]
        last = f" (their last lines: {'; '.join(tails)})" if tails else ""
        return f"not ready after {cfg.startup_timeout:g} s: {', '.join(sorted(missing))}{last}"
    error = None
    while error is None and not stop and not joined.ended.is_set():
        if time.monotonic() - joined.last > RUN_SILENT_S + LEASE_S:
            return f"no word from the run for {RUN_SILENT_S + LEASE_S:g} s"
        restarter.seq = joined.seq
        error = restarter.check()
        for r, c in sup.failed():
            proc = sup.procs.get(r)
            if proc is not None and not proc.spec.restartable and c != 0:
                error = f"{r} exited with code {c}: {sup.tail(r)}"
        time.sleep(0.2)
    return error


def join(args) -> int:
    roles = [r for r in args.roles.split(",") if r]
    if not roles or len(set(roles)) != len(roles):
        example = ",".join(SUBSYSTEM_NAMES[-2:])
        raise ValueError(f"invalid --roles {args.roles!r}: give each role once, e.g. {example}")
    robot = check_robot(args.robot)
    if not args.connect:
        raise ValueError("give the run's router: --connect ENDPOINT")
    for ep in args.connect:
        check_endpoint(ep)
    from common.security.certs import cert_roles
    from common.security.tls import Secure

    secure = Secure(args.secure, ROLE, robot) if args.secure else None
    if secure:  # this host's certificates, before anything starts (one line each)
        secure.check()
        for role in roles:
            if role in cert_roles():  # (a role that is none is refused below, by the run)
                Secure(args.secure, role, robot).check()
    conf = make_config((), args.connect, args.zenoh_config, "client", secure)
    # the run's router may not be up yet: keep trying to reach it for the whole --timeout
    conf.insert_json5("connect/timeout_ms", str(int(args.timeout * 1000)))
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = (Path(args.out) if args.out else Path("runs") / f"join-{stamp}").absolute()
    (out / "logs").mkdir(parents=True, exist_ok=True)
    with node_process(ROLE, robot, conf) as (node, stop):
        joined = Joined(node)
        stop.on_stop(joined.got.set)
        if not joined.got.wait(args.timeout) or stop:
            if stop:
                return 130
            raise ValueError(
                f"no run of {robot} at {', '.join(args.connect)} in {args.timeout:g} s"
            )
        msg = joined.settings
        cfg = run_config(msg["config"], args.secure)
        node.congestion = congestion_for(cfg.clock)
        expected = list(msg["remote"] or [])
        stray = [r for r in roles if r not in expected]
        if stray:
            raise ValueError(
                f"the run does not wait for {', '.join(stray)} from another host "
                f"(its --remote: {', '.join(expected) or 'none'})"
            )
        specs = [
            s for s in process_specs(cfg, args.connect[0], out / "unused.mcap") if s.role in roles
        ]
        tiers = priority.plan_tiers(
            cfg.rt_priority, cfg.priorities == "on", cfg.clock == "realtime"
        )
        sup = Supervisor(out, tiers)
        restarter = Restarter(
            sup, node, cfg.restarts, out, cfg.startup_timeout,
            reachable=lambda: (
                "plant" in node.alive() and time.monotonic() - joined.heard < OUT_OF_REACH_S
            ),
            last_contact=lambda: joined.heard,
        )  # fmt: skip
        error = None
        try:
            try:
                error = watch_roles(node, sup, restarter, joined, roles, specs, cfg, stop)
            except StartError as exc:  # (the others are stopped below)
                error = str(exc)
            restarter.flush_events()
            if error is not None:
                node.event("error", error, "error")
        finally:
            if joined.ended.is_set():  # the roles end on their own at the run's end
                deadline = time.monotonic() + OWN_END_S
                while time.monotonic() < deadline and any(
                    p.popen.poll() is None for p in sup.procs.values()
                ):
                    time.sleep(0.1)
            sup.stop(list(sup.procs))
    if not (stop or error):
        log(ROLE, "the run ended; every process stopped")
    return exit_code(error, bool(stop), None, "launch.py join")
