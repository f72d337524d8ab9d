"""One run, from launch.py: the router, the processes, the watch, the end, the summary.

launch.py runs the Zenoh router of the run (``--listen``; a process on another host joins
with ``--connect`` to it), starts every process (``supervisor.specs``) in its scheduling
tier, waits until each has declared its liveliness token, shows progress while the plant
steps the clock, restarts a controller or the recorder that dies or hangs (bounded),
stops everything (SIGINT -> SIGTERM -> SIGKILL) and writes ``summary.json`` beside the
recording, computed from the recording alone.
"""

from __future__ import annotations

import datetime as _dt
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from common import runfile
from common.bus.intake import Intake
from common.bus.messages import EVENT, STATE
from common.bus.transport import Inbox, check_endpoint, free_port, make_config
from common.config import RUN, RunConfig
from common.model.params import DT, INITIAL_STATE
from common.process import priority
from common.process.lifecycle import log, native_stdout_to_stderr, node_process
from common.reference.path import check_path, load_path
from common.security.tls import Secure

from .procs import StartError, Supervisor
from .progress import Progress
from .restart import Restarter
from .specs import connect_endpoint, process_roles, process_specs

#: how long the recorder may take to finish after the plant, s
RECORDER_FINISH_S = 30.0


@dataclass(frozen=True)
class LaunchConfig:
    """A run's settings and where launch.py's router listens (or, with ``router``, the
    fleet's router the run uses instead of running its own)."""

    run: RunConfig
    listen: tuple
    connect: tuple
    zenoh_config: str | None
    mode: str
    router: str | None = None

    @property
    def own_role(self) -> str:
        """launch.py's role on the bus: the router, or a client of a fleet's router."""
        return "launch" if self.router else "router"

    @property
    def endpoints(self) -> tuple:
        """Every endpoint launch.py listens on or connects to."""
        return self.listen + self.connect + ((self.router,) if self.router else ())

    def validate(self) -> LaunchConfig:
        """Everything checkable before a process starts; ValueError with a one-line reason."""
        self.run.validate()
        for ep in self.endpoints:
            check_endpoint(ep)
        if self.router and (self.listen or self.connect):
            raise ValueError("--router: a run on a fleet's router neither listens nor connects")
        if self.zenoh_config and not Path(self.zenoh_config).is_file():
            raise ValueError(f"Zenoh config file not found: {self.zenoh_config}")
        check_path(load_path(self.run.reference), INITIAL_STATE[:3], self.run.duration)
        if self.run.foxglove:  # the viewer's port, before anything starts
            from common.process.cli import parse_address

            check_listen("--foxglove", *parse_address(self.run.foxglove))
        if self.run.secure:  # every certificate checked before a process starts
            from common.security.tls import check_secure_endpoints, router_hosts

            check_secure_endpoints(self.endpoints)
            # the router's certificate names the host of every --listen endpoint, and the
            # host its processes connect to (TLS refuses the connection otherwise)
            listen = self.listen or ("tls/127.0.0.1:0",)
            hosts = () if self.router else router_hosts(listen, connect_endpoint(listen[0]))
            remote = set(self.run.remote_roles)  # their certificates are on their hosts
            for role in (self.own_role, *process_roles(self.run)):
                if role not in remote:
                    secure = Secure(self.run.secure, role, self.run.robot)
                    secure.check(hosts if role == "router" else ())
        return self


def run(config: LaunchConfig) -> int:
    """The whole run; its exit code (0, 1 on a failed run, 130 when interrupted)."""
    cfg = config.run
    # launch.py takes the control tier before its router's threads start (they inherit it)
    tiers = priority.plan_tiers(cfg.rt_priority, cfg.priorities == "on", cfg.clock == "realtime")
    tiers.roles["launch"] = "control"
    out = run_directory(cfg.out)
    provenance = runfile.provenance()
    (out / "run.toml").write_text(runfile.dumps(cfg, provenance), encoding="utf-8")
    if config.router:  # a fleet's router: launch.py is one of its clients
        listen, where = [], f"the fleet's router at {config.router}"
        secure = Secure(cfg.secure, "launch", cfg.robot) if cfg.secure else None
        conf = make_config((), [config.router], config.zenoh_config, "client", secure)
        children = config.router
    else:
        proto = "tls" if cfg.secure else "tcp"
        listen = list(config.listen) or [f"{proto}/127.0.0.1:{free_port()}"]
        where = f"Zenoh router on {', '.join(listen)}"
        conf = make_config(
            listen, list(config.connect), config.zenoh_config, config.mode, *router_security(cfg)
        )
        children = connect_endpoint(listen[0])
    sup = Supervisor(out, tiers)
    t_start = time.monotonic()
    with node_process("launch", cfg.robot, conf, clock=cfg.clock) as (node, stop):
        watch = Watch(cfg, node, sup, out)
        announcer = RunAnnouncer(node, cfg).start()
        try:
            log("launch", f"run directory {out}; {where}")
            log("launch", f"priorities: {tiers.describe()}")
            specs = process_specs(cfg, children, out / "run.mcap")
            try:
                start_and_watch(watch, sup, specs, stop, t_start)
            except StartError as exc:  # (the others are stopped below)
                watch.fail(str(exc))
        finally:
            announcer.stop()  # the joined hosts stop their roles
            # controllers and plant first, the recorder last so that it records their ends;
            # the viewer serves on (keep_serving)
            sup.stop([r for r in sup.procs if r not in ("recorder", "viewer")])
            sup.stop(["recorder"], grace=10.0)
            watch.intake.close()
    rec = sup.procs.get("recorder")
    rec_code = rec.popen.returncode if rec is not None else None
    wall_s = time.monotonic() - t_start
    # every process of the run has stopped: the summary reads the whole recording, a second
    # of CPU and more, which at the control tier (SCHED_FIFO) would hold a core from every
    # other process of that tier on the machine: another run's controllers and router
    priority.lower_to(priority.BACKGROUND_NICE)
    try:  # (Ctrl-C is Python's own again here)
        summarise_run(cfg, out, sup, watch.error, bool(stop), wall_s, provenance)
        code = exit_code(watch.error, bool(stop), rec_code)
        keep_serving(cfg, sup, bool(stop))
    except KeyboardInterrupt:
        sup.stop()
        return exit_code(None, True, None)
    return code


def start_and_watch(watch: Watch, sup: Supervisor, specs, stop, t_start: float) -> None:
    """Start the run's processes and watch it to its end. The recorder first, and ready
    before any other starts: it records every process's start (its ready event lists what
    it reads) however fast that is; a recorder that cannot start or connect fails the run
    at once (naming it, with its last lines), and nothing else is started."""
    cfg = watch.cfg
    recorder = [s for s in specs if s.role == "recorder"]
    for spec in recorder:
        sup.start(spec)
    remote = set(cfg.remote_roles)
    if remote:
        log("launch", f"waiting for {', '.join(sorted(remote))} from other hosts")
    if watch.until_ready(stop, t_start, {s.role for s in recorder}):
        for spec in specs:
            if spec.role != "recorder" and spec.role not in remote:
                sup.start(spec)
        if watch.until_ready(stop, t_start, set(sup.procs) | remote):
            took = time.monotonic() - t_start
            n = len(sup.procs) + len(remote)
            log("launch", f"all {n} processes ready after {took:.1f} s")
    elif not stop:
        watch.fail(watch.exited_before_ready("no other process was started"))
    watch.until_end(stop)


def keep_serving(cfg: RunConfig, sup: Supervisor, interrupted: bool) -> None:
    """``--foxglove``: after the run (unless it was interrupted) the viewer serves on until
    Ctrl-C or SIGTERM, so that the app keeps the run and a late client still gets it."""
    from common.process.cli import parse_address
    from common.process.lifecycle import Stop

    viewer = sup.procs.get("viewer")
    if viewer is None:
        return
    if not interrupted and viewer.popen.poll() is None:
        host, port = parse_address(cfg.foxglove)
        log("launch", f"the live view serves the run on ws://{host}:{port} until Ctrl-C")
        stop = Stop()
        with stop.handling():
            while not stop.wait(0.5) and viewer.popen.poll() is None:
                pass
    sup.stop(["viewer"])


class RunAnnouncer:
    """The run's settings on ``run`` every second (``RunMessage``), for the hosts that
    join it; at the end, ``ends`` (three times, a second's worth)."""

    PERIOD_S = 1.0

    def __init__(self, node, cfg: RunConfig):
        import threading

        self.node, self.cfg = node, cfg
        self.n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="announce", daemon=True)

    def start(self) -> RunAnnouncer:
        self._thread.start()
        return self

    def send(self, ends: bool) -> None:
        from common.bus.messages import RunMessage

        msg = RunMessage(
            seq=self.n,
            t=0.0,
            config=self.cfg.as_dict(scopes=(RUN,)),
            remote=list(self.cfg.remote_roles),
            ends=ends,
        )
        self.n += 1
        try:
            self.node.send(self.node.keys.run, msg)
        except Exception:  # a closing session: the joined hosts see the plant's end
            pass

    def _run(self) -> None:
        while True:
            self.send(False)
            if self._stop.wait(self.PERIOD_S):
                return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2 * self.PERIOD_S)
        for _ in range(3):
            self.send(True)
            time.sleep(0.05)


def check_listen(flag: str, host: str, port: int) -> None:
    """ValueError (one line) unless a TCP server can listen on ``host:port``."""
    import socket

    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
    except OSError as exc:
        raise ValueError(f"{flag}: cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def router_security(cfg: RunConfig) -> tuple:
    """(Secure, access rules) of the run's router, or (None, None) for an open run; a
    secure router logs Zenoh's warnings (a refused connection is a line there)."""
    if not cfg.secure:
        return None, None
    import zenoh

    from common.security.access import access_control

    native_stdout_to_stderr()
    zenoh.init_log_from_env_or("warn")  # a refused connection: a line in launch.py's log
    return Secure(cfg.secure, "router", cfg.robot), access_control([cfg.robot])


def run_directory(out: str | None) -> Path:
    """The run directory (created, with its logs/), absolute: ``out`` or runs/<timestamp>
    under the current directory (never beside the source: an installed package's is not
    the user's)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = (Path(out) if out else Path("runs") / stamp).absolute()
    if path.exists() and (path / "run.mcap").exists():
        raise ValueError(f"run directory {path} already holds a recording; choose another --out")
    (path / "logs").mkdir(parents=True, exist_ok=True)
    return path


class Watch:
    """What launch.py sees of the run: states (progress), events (errors, the end), the
    processes (exits, hangs, restarts). What it decodes is admitted and counted like every
    other receiver's (``common.bus.intake``)."""

    def __init__(self, cfg: RunConfig, node, sup: Supervisor, out: Path):
        self.cfg, self.node, self.sup = cfg, node, sup
        self.restarter = Restarter(sup, node, cfg.restarts, out, cfg.startup_timeout)
        self.progress = Progress(cfg.steps, cfg.quiet)
        self.error: str | None = None
        self.finished = False
        self.intake = Intake(Inbox(), None, node, self._step)
        node.subscribe(node.keys.state, self.on_state)
        node.subscribe(node.keys.event_any, self.on_event)

    def _step(self) -> tuple[int, float]:
        """The newest step seen (to stamp launch.py's rejection events with)."""
        return self.restarter.seq, self.restarter.seq * DT

    def on_state(self, sample) -> None:
        self.intake.receive(sample, STATE, self._state)

    def _state(self, msg: dict) -> None:
        self.restarter.seq = max(self.restarter.seq, msg["seq"])
        self.progress.update(msg["seq"], self.sup.lock)

    def on_event(self, sample) -> None:
        self.intake.receive(sample, EVENT, self._event)

    def _event(self, msg: dict) -> None:
        ours = set(self.sup.procs) | set(self.cfg.remote_roles)
        if self.cfg.remote_roles:
            ours.add("supervisor")  # a joined host's: its roles beyond their restarts
        if msg["source"] not in ours:
            # not one of this run's processes
            return
        if msg["level"] == "error" and self.error is None:
            self.error = f"{msg['source']}: {msg['text']}"
        if msg["source"] == "plant" and msg["kind"] == "finished":
            self.finished = True
            self.intake.close()  # the final counts, while the recorder still records

    def fail(self, text: str | None) -> None:
        self.error = self.error or text

    def until_ready(self, stop, t_start: float, roles: set[str]) -> bool:
        """Wait until every one of ``roles`` has declared its token; False when one
        fails, the startup timeout (counted from ``t_start``) passes, or Ctrl-C."""
        timeout = self.cfg.startup_timeout
        left = max(0.0, t_start + timeout - time.monotonic())
        missing = self.node.wait_alive(roles, left, lambda: bool(stop) or bool(self.sup.failed()))
        if stop or self.sup.failed():
            return False
        if missing:
            tails = [f"{r}: {self.sup.tail(r)}" for r in sorted(missing) if self.sup.tail(r)]
            last = f" (their last lines: {'; '.join(tails)})" if tails else ""
            self.fail(f"not ready after {timeout:g} s: {', '.join(sorted(missing))}{last}")
            return False
        return True

    def exited_before_ready(self, then: str) -> str | None:
        """The one line of a process that exited before the run was ready, or None."""
        for r, c in self.sup.failed():
            return f"{r} exited with code {c} before it was ready ({then}): " + (
                self.sup.tail(r) or "no output"
            )
        return None

    def until_end(self, stop) -> None:
        """Until the plant exits, something fails, or Ctrl-C; then the restart events and
        the recorder's end."""
        while self.error is None and not stop:
            if not self.sup.started("plant"):  # (a failed start has said why: this is a guard)
                self.fail("plant was never started")
                break
            code = self.sup.wait("plant", 0.2)
            if code is not None:
                if code != 0:
                    self.fail(f"plant exited with code {code}: {self.sup.tail('plant')}")
                break
            self.check_processes()
        if not stop:
            self.restarter.flush_events()
        if sys.stderr.isatty() and not self.cfg.quiet:
            print(file=sys.stderr)
        if self.error is None and not stop and self.sup.wait("recorder", RECORDER_FINISH_S) is None:
            self.fail(f"recorder did not finish within {RECORDER_FINISH_S:g} s of the plant")

    def check_processes(self) -> None:
        """Before the plant's finished event, a controller or the recorder that dies or
        hangs is restarted; after it the others end on their own (code 0)."""
        if not self.finished:
            try:
                self.fail(self.restarter.check())
            except StartError as exc:  # a restart that could not start
                self.fail(str(exc))
        procs = self.sup.procs
        for r, c in self.sup.failed():
            if r == "plant":
                continue
            # code 0: it saw the run's end (the final state), maybe before launch.py saw
            # the plant's finished event; a non-zero code it cannot be restarted from, or
            # one after the end, fails the run
            if c != 0 and (not procs[r].spec.restartable or self.finished):
                self.fail(f"{r} exited with code {c}: {self.sup.tail(r)}")
                return


def summarise_run(
    cfg: RunConfig, out: Path, sup, error, interrupted: bool, wall_s: float, provenance: dict
):
    """Summarise the run from its recording (every segment in ``out``: run.mcap, then the
    run-<n>.mcap of each restarted recorder, each finished or recovered up to its last
    flush), write summary.json and print the table."""
    from analysis.summary import format_table, summarise
    from common.recording.mcap_io import read_run, run_segments

    mcap = out / "run.mcap"
    if not run_segments(out):
        print(f"launch.py: no recording in {out}: no summary", file=sys.stderr)
        return
    try:
        run = read_run(out)
        records = run.messages(valid_only=True)
        extra = {
            "dmpc": cfg.dmpc if cfg.controller == "dmpc" else None,
            "clock": cfg.clock,
            "reference": cfg.reference,
            "duration_s": cfg.duration,
            "horizon": cfg.horizon,
            "disturbance": cfg.disturbance,
            "config": cfg.as_dict(),
            "effective": cfg.effective(),
            "provenance": provenance,  # as run.toml has it
            "wall_time_s": wall_s,
            "interrupted": interrupted,
            "priorities": sup.tiers.summary(),
            "error": error,
            **recording_fields(run, records),
        }
        summary = summarise(records, cfg.controller, str(mcap), extra=extra)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(format_table(summary), file=sys.stdout, flush=True)
        if len(run.segments) > 1 or not run.finished:
            parts = [
                f"{Path(s.path).name}: {'finished' if s.finished else 'unfinished (recovered)'}, "
                f"{s.messages} messages"
                for s in run.segments
            ]
            print("recording segments  " + "; ".join(parts), flush=True)
        print(f"summary: {out / 'summary.json'}", flush=True)
    except Exception as exc:  # a broken recording must not hide the run's outcome
        print(f"launch.py: could not summarise {mcap}: {exc}", file=sys.stderr)


def exit_code(error: str | None, interrupted: bool, rec_code, prog: str = "launch.py") -> int:
    """The exit code of a run (or of ``prog``'s part of one), said in one line."""
    if interrupted:
        print(f"{prog}: interrupted; every process stopped", file=sys.stderr)
        return 130
    if error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 1
    if rec_code not in (0, None):
        print(f"launch.py: error: recorder exited with code {rec_code}", file=sys.stderr)
        return 1
    return 0


def recording_fields(run, records) -> dict:
    """The summary's account of the recording it was computed from: ``recording_segments``
    [{path, finished, messages}], ``recording_finished`` (every segment finished by its
    recorder) and ``recording_gaps``: the ranges [first, last] of step numbers with no
    recorded state between the first and the last recorded one (what a killed recorder
    lost before its successor started). ``records``: the run's valid messages."""
    from common.bus.keys import parse_key

    seqs = sorted({m.data["seq"] for m in records if parse_key(m.topic) == ("state", None)})
    gaps = [[a + 1, b - 1] for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1]
    return {
        "recording_segments": [s.as_dict() for s in run.segments],
        "recording_finished": run.finished,
        "recording_gaps": gaps,
    }
