"""Zenoh sessions for every process: one set of CLI flags, one way to open a session.

Layout (measured on these machines): ``launch.py`` runs a Zenoh *router* listening on the run's
``--listen`` endpoint; every other process is a *client* that ``--connect``s to it. A
process on another host joins the run the same way: ``--connect tcp/<launch host>:<port>``.
Multicast scouting is off unless a ``--zenoh-config`` file says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
import time

import zenoh

from common.bus.rejections import RejectionCounts
from common.process import heartbeat

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def free_port() -> int:
    """A TCP port on loopback that is free now (for a run's own router endpoint)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def add_zenoh_args(parser: argparse.ArgumentParser, mode_default: str = "client") -> None:
    g = parser.add_argument_group("Zenoh")
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)",
    )
    g.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a Zenoh JSON5 configuration file; --listen/--connect are applied on top",
    )
    g.add_argument(
        "--mode",
        choices=("peer", "client", "router"),
        default=mode_default,
        help=f"Zenoh mode (default {mode_default})",
    )


def faults_from_args(args, role: str):
    """The FaultInjector of ``--faults`` (None without); a bad spec is a one-line ValueError."""
    from common.bus.faults import FaultInjector, parse_faults

    rules = parse_faults(getattr(args, "faults", None))
    return FaultInjector(rules, getattr(args, "fault_seed", 0), role) if rules else None


def check_endpoint(ep: str) -> str:
    """Reject an endpoint that is not of the form proto/address (one-line reason)."""
    if (
        not isinstance(ep, str)
        or "/" not in ep
        or ep.startswith("/")
        or ep.endswith("/")
        or any(c.isspace() for c in ep)
    ):
        raise ValueError(f"invalid Zenoh endpoint {ep!r}: expected e.g. tcp/127.0.0.1:7447")
    return ep


#: batches a link's queue of ordinary (data priority) messages holds before congestion
TX_QUEUE_BATCHES = 16
ZENOH_DEFAULT_QUEUE = 2
#: how a client retries its router after losing it, ms
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
#: worker threads of Zenoh's receiving runtime in a process with many links (a router, a
#: peer; Zenoh's default is 2). Zenoh sets a 10 s SO_LINGER on its TCP and TLS sockets, so
#: dropping a link whose peer vanished with data still unsent blocks the closing thread in
#: close() until the data is delivered or 10 s pass. With 2 threads, a host cut off with
#: two links or more (its lease ran out) took both, and the router forwarded nothing to
#: anyone (measured: 5.3 to 5.5 s from the lease's end, until the link came back; gdb found
#: both threads in close() under TlsStream's drop). With 8, up to 7 such links at once
#: leave a thread to route the others. Idle workers cost no CPU.
RX_THREADS = 8


def use_rx_threads(n: int = RX_THREADS) -> None:
    """Give this process's Zenoh ``n`` receiving threads, unless ``ZENOH_RUNTIME`` (Zenoh's
    own setting) says otherwise. Zenoh reads it once, when it first starts a runtime: before
    the process's first session opens."""
    os.environ.setdefault("ZENOH_RUNTIME", f"(rx: (worker_threads: {int(n)}))")


def make_config(
    listen=(),
    connect=(),
    config_file: str | None = None,
    mode: str = "client",
    secure=None,
    access: dict | None = None,
) -> zenoh.Config:
    """A Zenoh config: the file (if any), then mode, endpoints, no multicast, timestamps;
    with ``secure`` (``common.security.tls.Secure``) mutual TLS on every link, and at a
    router ``access`` (``common.security.access``)."""
    if config_file:
        try:
            conf = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own error types
            raise ValueError(
                f"cannot read Zenoh config {config_file}: {str(exc).splitlines()[0][:200]}"
            ) from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode))
    if mode in ("router", "peer"):  # many links: a vanished one must not stop the others
        use_rx_threads()
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    conf.insert_json5("timestamping/enabled", "true")
    # room for a burst on a healthy link: the messages a step waits for are express (one
    # per batch, ``node.EXPRESS``) and Zenoh's default queue holds 2 batches, so a
    # wall-clock run's DROP publications were lost whenever a link's sending thread was a
    # millisecond late
    # a client whose link came back reconnects within a second (Zenoh's default backs off
    # to 4 s between attempts), unless a --zenoh-config file says otherwise
    if mode == "client" and json.loads(conf.get_json("connect/retry")) is None:
        conf.insert_json5("connect/retry", json.dumps(RECONNECT))
    # (unless a --zenoh-config file sets it)
    queue = "transport/link/tx/queue/size/data"
    if not config_file or json.loads(conf.get_json(queue)) == ZENOH_DEFAULT_QUEUE:
        conf.insert_json5(queue, str(TX_QUEUE_BATCHES))
    if secure is not None:
        from common.security.tls import check_secure_endpoints

        check_secure_endpoints(list(listen) + list(connect))
        secure.apply(conf, listening=bool(listen) and mode == "router", access=access)
    return conf


def config_from_args(args, secure=None) -> zenoh.Config:
    return make_config(args.listen, args.connect, args.zenoh_config, args.mode, secure)


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session; a failure (bad endpoint, port in use) becomes a one-line ValueError."""
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise ValueError(f"cannot open Zenoh session: {str(exc).splitlines()[0][:200]}") from None


class Inbox:
    """Thread-safe store of the newest messages, fed by Zenoh callbacks, waited on by the
    process's main thread (``wait_for``). Keeps messages by key; readers look them up."""

    def __init__(self, latest_order=None):
        """``latest_order(msg)``: when given, ``latest`` keeps the message of highest order
        (e.g. (seq, round)): a late, older message never replaces a newer one."""
        self._order = latest_order
        self._cv = threading.Condition()
        self._items: dict[tuple, dict] = {}
        self._latest: dict[str, dict] = {}
        self.counts = RejectionCounts()  #: what was rejected on the way in
        self.closed = False

    def put(self, slot: tuple, msg: dict, latest_key: str | None = None) -> None:
        with self._cv:
            self._items[slot] = msg
            if latest_key is not None:
                old = self._latest.get(latest_key)
                if old is None or self._order is None or self._order(msg) >= self._order(old):
                    self._latest[latest_key] = msg
            self._cv.notify_all()

    def reject(self, reason: str, key: str | None = None) -> None:
        """Count one rejected message, by reason and by the key it came on."""
        self.counts.count(reason, key)

    @property
    def rejected(self) -> dict:
        """The rejection counts by reason."""
        return self.counts.snapshot()["by_reason"]

    def rejections(self) -> dict:
        """Cumulative rejection counts: {"total", "by_reason", "by_key"} (a snapshot)."""
        return self.counts.snapshot()

    def pop(self, slot: tuple):
        with self._cv:
            return self._items.pop(slot, None)

    def get(self, slot: tuple):
        with self._cv:
            return self._items.get(slot)

    def latest(self, key: str):
        with self._cv:
            return self._latest.get(key)

    def seqs(self, kind: str) -> list[int]:
        """The step numbers held for slots of this kind."""
        with self._cv:
            return [slot[1] for slot in self._items if slot[0] == kind]

    def discard_before(self, seq: int) -> None:
        """Forget messages of steps before seq (slots are (kind, ..., seq, ...))."""
        with self._cv:
            for slot in [s for s in self._items if s[1] < seq]:
                del self._items[slot]

    def wait_for(self, predicate, timeout: float):
        """Wait until predicate() (called under the lock) is truthy; return its value, or
        None on timeout or close."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                heartbeat.beat()  # a loop that waits is alive
                v = predicate()
                if v or self.closed:
                    return v
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(min(left, heartbeat.PERIOD_S))

    def close(self) -> None:
        with self._cv:
            self.closed = True
            self._cv.notify_all()
