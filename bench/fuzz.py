"""A fuzzer for a running run: seeded garbage on every key of the run, from a session that
joins it like any other process.

    python -m bench.fuzz --connect tcp/127.0.0.1:7447 --robot rov0 --duration 20 --seed 1

It connects to the run's Zenoh endpoint (launch.py's ``--listen``) as a client, listens to
``state``, ``reference``, ``plan/*`` and ``round/*`` (to replay real messages later), and
publishes at ``--rate`` messages a second, each on a key and in a category drawn from
``random.Random(seed)``:

* on ``state``, ``reference``, ``plan/<controller>`` and ``round/<controller>`` (every
  controller name, in the run or not), ``thrust``, ``event`` and ``path``: broken JSON,
  wrong types (``true`` in a number array, a number as a string, null...), wrong lengths,
  NaN and +-Infinity, values beyond their limits, a ``t`` that is not ``seq * 0.1 s``;
* on ``plan/*``: plans from unknown controllers (on ``plan/<unknown>``, or naming one);
* on ``state``, ``reference``, ``plan/*`` and ``round/*``: replays of real messages
  captured at least ten steps earlier (old seq) and duplicates of the newest one, byte for
  byte;
* large messages, about ``--large-bytes`` (1 MiB) each at ``--large-rate`` (3) a second on
  any key: a flood;
* heavy messages (``--heavy-rate``, none by default): ``--heavy-bytes`` (200 KB) of valid
  JSON under the size cap, on ``state``, ``reference``, the subsystems' round keys and a
  plan key, that a receiver must parse whole before it can tell it is not a message (a vector of
  thousands of numbers): the flood that costs the receivers most, which their per-publisher
  byte budget (``common.bus.admission``) limits.

Every message of the first three kinds is checked, before it is sent, to be invalid for
``common.bus.messages.decode_on_key`` (drawn again if not), so that every process that
decodes it must reject it: the counts it prints are what the run must have counted. Replays
and duplicates are valid messages, rejected by their receivers as ``stale_seq`` or
``duplicate``. It sends nothing that is a valid new message (a spoof: the run cannot tell
one from the real thing without authentication). At the end it prints how many it sent
per key and category (``--json FILE`` also writes them, with the SHA-256 of every payload
sent per key). Publications use congestion control BLOCK: none is dropped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import sys
import threading
import time
from collections import defaultdict, deque

from common.bus.keys import CONTROLLERS, Keys, check_robot, parse_key
from common.bus.messages import MessageError, decode_on_key
from common.bus.transport import make_config, open_session
from common.control.registry import SUBSYSTEM_NAMES
from common.model.params import DT
from common.process.cli import Parser, positive_float

#: categories of garbage: every message of these is invalid for decode_on_key
INVALID = (
    "broken_json",
    "wrong_types",
    "wrong_lengths",
    "non_finite",
    "beyond_limits",
    "bad_time",
    "unknown_controller",
    "large",
    "heavy",
)
#: copies of real messages: valid, rejected by their receivers as stale_seq or duplicate
COPIES = ("replay", "duplicate")
CATEGORIES = INVALID + COPIES
#: controller names that are not controllers (one key chunk each)
UNKNOWN_NAMES = ("fuzz", "sway", "Surge", "surge2", "cmpc_", "x" * 40, "plant", "recorder")
#: replays are of messages at least this many steps older than the newest captured
REPLAY_AGE = 10
#: seconds the session stays open after the last message (closed at once, the last large
#: messages were seen lost between the router and some receivers)
LINGER_S = 1.0
#: tries to draw an invalid payload before a category is given up for one message
TRIES = 20
#: deepest nesting of the broken JSON it sends: past orjson's 1024 levels (the processes)
#: and the standard library's ~1000 (the recording's reader), both of which must reject it
MAX_DEPTH = 5000


def _add_target_args(ap: Parser) -> None:
    """--connect, --robot, --duration and --seed: which run, how long, which garbage."""
    ap.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=(
            "the run's Zenoh endpoint (launch.py --listen), e.g. tcp/127.0.0.1:7447 "
            "(required, repeatable)"
        ),
    )
    ap.add_argument("--robot", default="rov0", help="robot name: keys dmpc/<robot>/...")
    ap.add_argument("--duration", type=positive_float, default=20.0, help="seconds of fuzzing")
    ap.add_argument("--seed", type=int, default=1, help="seed of the garbage (random.Random)")


def _add_rate_args(ap: Parser) -> None:
    """--rate, --large-*, --heavy-*: how many messages of each size a second, how large."""
    ap.add_argument(
        "--rate",
        type=float,
        default=50.0,
        help="small messages per second, all keys together (0: none)",
    )
    ap.add_argument(
        "--large-rate", type=float, default=3.0, help="large messages per second (0: none)"
    )
    ap.add_argument(
        "--large-bytes", type=int, default=1 << 20, help="size of a large message, bytes"
    )
    ap.add_argument(
        "--heavy-rate",
        type=float,
        default=0.0,
        help=(
            "heavy messages per second: valid JSON, under the size cap, that must be parsed "
            "whole to be rejected (0: none)"
        ),
    )
    ap.add_argument(
        "--heavy-bytes",
        type=int,
        default=200_000,
        help="size of a heavy message, bytes (under the 256 KiB cap)",
    )


def _add_output_and_zenoh_args(ap: Parser) -> None:
    """--json (where the counts go) and --zenoh-config, --mode (how the session opens)."""
    ap.add_argument(
        "--json",
        metavar="FILE",
        default=None,
        help="also write the counts (and payload digests) to FILE as JSON",
    )
    ap.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a Zenoh JSON5 configuration file; --connect is applied on top",
    )
    ap.add_argument("--mode", choices=("peer", "client"), default="client", help="Zenoh mode")


def build_parser() -> Parser:
    ap = Parser(
        prog="bench.fuzz",
        description=(
            "Publish seeded garbage on every key of a running run (broken JSON, wrong types "
            "and lengths, NaN and infinity, values beyond limits, unknown controllers, "
            "replays, duplicates, large messages) and print how many of each were sent."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_target_args(ap)
    _add_rate_args(ap)
    _add_output_and_zenoh_args(ap)
    return ap


def check_args(ap: Parser, cfg) -> None:
    if not cfg.connect:
        ap.error("--connect ENDPOINT is required (the run's --listen endpoint)")
    try:
        check_robot(cfg.robot)
    except ValueError as exc:
        ap.error(str(exc))
    if not (cfg.large_rate >= 0 and cfg.large_rate <= 100):
        ap.error(f"--large-rate: expected a number in 0..100, got {cfg.large_rate:g}")
    if not (1024 <= cfg.large_bytes <= 64 << 20):
        ap.error(f"--large-bytes: expected 1024..{64 << 20}, got {cfg.large_bytes}")
    if not (0 <= cfg.heavy_rate <= 1000):
        ap.error(f"--heavy-rate: expected a number in 0..1000, got {cfg.heavy_rate:g}")
    if not (1024 <= cfg.heavy_bytes <= 250_000):
        ap.error(
            f"--heavy-bytes: expected 1024..250000 (under the size cap), got {cfg.heavy_bytes}"
        )
    if not (0 <= cfg.rate <= 10_000):
        ap.error(f"--rate: expected a number in 0..10000 messages a second, got {cfg.rate:g}")


# -- valid templates (mutated into garbage) --------------------------------------------------
def _state_template(seq: int, t: float) -> dict:
    """A valid ``state`` message at step seq."""
    return {
        "seq": seq,
        "t": t,
        "eta": [0.5, 0.0, 0.1, 0.0, 0.0, 0.2],
        "nu": [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        "eta_ref": [0.5, 0.0, 0.1, 0.0, 0.0, 0.2],
        "nu_ref": [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        "final": False,
    }


def _reference_template(seq: int, t: float) -> dict:
    """A valid ``reference`` message at step seq (a horizon of 6)."""
    return {
        "seq": seq,
        "t": t,
        "target": "feasible",
        "x_ref": [[0.5, 0, 0.1, 0, 0, 0.2, 0.1, 0, 0, 0, 0, 0]] * 7,
        "u_ref": [[1.0, 0.0, 0.0, 0.0, 0.0]] * 6,
    }


def _plan_template(seq: int, t: float, controller: str) -> dict:
    """A valid plan of ``controller`` at step seq: u shaped as that controller's."""
    if controller == "cmpc":  # all five inputs over the horizon
        u = [[0.5] * 5] * 6
    elif controller == "bsc":  # the five inputs of this step
        u = [0.5] * 5
    else:  # a subsystem's one input over the horizon
        u = [0.5] * 6
    return {
        "seq": seq,
        "t": t,
        "controller": controller,
        "round": 0,
        "final": True,
        "u": u,
        "x_pred": [[0.5, 0, 0.1, 0, 0, 0.2, 0.1, 0, 0, 0, 0, 0]] * 7,
        "solve_ms": 0.2,
        "status": "ok",
        "iterations": 2,
        "peer_seq": {SUBSYSTEM_NAMES[1]: seq - 1},
        "stale": False,
    }


def _thrust_template(seq: int, t: float) -> dict:
    """A valid ``thrust`` message at step seq, stamped now."""
    return {
        "seq": seq,
        "t": t,
        "u_cmd": [1.0, 0.0, 0.0, 0.0, 0.0],
        "thrusts": [0.5, 0.5, 0.0, 0.0, 0.0],
        "tau": [1.0, 0, 0, 0, 0, 0],
        "disturbance": [0.0] * 6,
        "saturated": False,
        "state_stamp_ns": time.time_ns(),
        "plans_in_ns": time.time_ns(),
        "deadline_miss": {},
    }


def _event_template(seq: int, t: float) -> dict:
    """A valid ``event`` message at step seq, from the fuzzer."""
    return {
        "seq": seq,
        "t": t,
        "source": "fuzz",
        "level": "info",
        "kind": "fuzz",
        "text": "a fuzzed event",
    }


def _path_template() -> dict:
    """A valid ``path`` message (always step 0)."""
    return {
        "seq": 0,
        "t": 0.0,
        "points": [[0.5, 0.0, 0.0], [0.5, 0.1, 0.0]],
        "target_points": [[0.5, 0.0, 0.0], [0.5, 0.1, 0.0]],
        "dt": DT,
    }


def _template(kind: str, seq: int, controller: str = SUBSYSTEM_NAMES[0]) -> dict:
    """A valid message of ``kind`` at step seq (the starting point of a mutation)."""
    t = seq * DT
    if kind == "state":
        return _state_template(seq, t)
    if kind == "reference":
        return _reference_template(seq, t)
    if kind == "plan":
        return _plan_template(seq, t, controller)
    if kind == "thrust":
        return _thrust_template(seq, t)
    if kind == "event":
        return _event_template(seq, t)
    if kind == "path":
        return _path_template()
    raise KeyError(kind)


#: numeric fields of each kind: (field, "vector" | "matrix" | "number" | "int")
_NUMERIC = {
    "state": [
        ("eta", "vector"),
        ("nu", "vector"),
        ("eta_ref", "vector"),
        ("nu_ref", "vector"),
        ("t", "number"),
        ("seq", "int"),
    ],
    "reference": [("x_ref", "matrix"), ("u_ref", "matrix"), ("t", "number"), ("seq", "int")],
    "plan": [
        ("u", "vector"),
        ("x_pred", "matrix"),
        ("solve_ms", "number"),
        ("round", "int"),
        ("iterations", "int"),
        ("seq", "int"),
    ],
    "thrust": [
        ("u_cmd", "vector"),
        ("thrusts", "vector"),
        ("tau", "vector"),
        ("disturbance", "vector"),
        ("seq", "int"),
    ],
    "event": [("t", "number"), ("seq", "int"), ("stamp_ns", "int")],
    "path": [("points", "matrix"), ("target_points", "matrix"), ("dt", "number")],
}
#: a value beyond its limit, per (kind, field)
_BEYOND = {
    "state": [
        ("eta", 3, 2.0),
        ("eta", 4, -1.6),
        ("eta", 0, 5e4),
        ("nu", 5, 500.0),
        ("seq", None, -1),
        ("seq", None, 10**12),
    ],
    "reference": [("x_ref", 3, 3.0), ("u_ref", 0, 5e4), ("seq", None, -5)],
    "plan": [
        ("u", 0, 50.0),
        ("u", 2, -8.5),
        ("round", None, 5000),
        ("iterations", None, -1),
        ("seq", None, -1),
    ],
    "thrust": [
        ("thrusts", 0, 60.0),
        ("thrusts", 4, -200.0),
        ("u_cmd", 0, 9.0),
        ("u_cmd", 1, -10.5),
        ("tau", 0, 1e5),
    ],
    "event": [("seq", None, -1), ("stamp_ns", None, -1), ("seq", None, 10**10)],
    "path": [("points", 0, 2e4), ("dt", None, 1e5)],
}


class Fuzzer:
    """Draws the garbage; knows the run's keys and the real messages captured so far."""

    def __init__(self, robot: str, seed: int, large_bytes: int, heavy_bytes: int = 200_000):
        self.keys = Keys(robot)
        self.rng = random.Random(seed)
        self.large_bytes = large_bytes
        self.heavy_bytes = heavy_bytes
        self._heavy: dict[str, bytes] = {}  # key -> its heavy payload
        # final plans (the plant reads them) and every round's (the peers read them)
        self.plan_keys = [self.keys.plan(c) for c in CONTROLLERS] + [
            self.keys.plan(n) for n in UNKNOWN_NAMES[:3]
        ]
        self.plan_keys += [self.keys.round(c) for c in CONTROLLERS] + [
            self.keys.round(UNKNOWN_NAMES[0])
        ]
        k = self.keys
        self.kind_of = {
            k.state: "state",
            k.reference: "reference",
            k.thrust: "thrust",
            k.event("fuzz"): "event",
            k.path: "path",
            **{p: "plan" for p in self.plan_keys},
        }
        #: where heavy messages go: keys every control process decodes
        self.heavy_keys = (
            [k.state, k.reference]
            + [k.round(c) for c in CONTROLLERS[:5]]
            + [k.plan(CONTROLLERS[0])]
        )
        self.captured: dict[str, deque] = defaultdict(
            lambda: deque(maxlen=400)
        )  # key -> (seq, payload)
        self.newest_seq = 0
        self._lock = threading.Lock()
        self.sent: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self.digests: dict[str, list[str]] = defaultdict(list)
        self.gave_up = 0  #: draws of an invalid payload that failed TRIES times (not sent)

    # -- capture ------------------------------------------------------------------------
    def on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        try:
            msg = decode_on_key(key, payload)
        except MessageError:
            return
        with self._lock:
            self.captured[key].append((msg["seq"], payload))
            self.newest_seq = max(self.newest_seq, msg["seq"])

    # -- drawing ------------------------------------------------------------------------
    def categories(self, key: str) -> list[str]:
        kind = self.kind_of[key]
        cats = ["broken_json", "wrong_types", "wrong_lengths", "non_finite", "beyond_limits"]
        if kind in ("state", "reference", "plan", "thrust"):
            cats.append("bad_time")
        if kind == "plan":
            cats.append("unknown_controller")
        if kind in ("state", "reference", "plan"):
            cats += ["replay", "duplicate"]
        return cats

    def draw(self, large: bool = False, heavy: bool = False) -> tuple[str, str, bytes] | None:
        """(key, category, payload) of the next message, or None when nothing fits (a
        replay before anything was captured)."""
        rng = self.rng
        key = rng.choice(self.heavy_keys if heavy else sorted(self.kind_of))
        if heavy:
            cat = "heavy"
        elif large:
            cat = "large"
        else:
            cat = rng.choice(self.categories(key))
        if cat in COPIES:
            payload = self._copy(key, cat)
            if payload is None:
                return None
            return key, cat, payload
        for _ in range(TRIES):
            k2, payload = self._invalid(key, cat)
            if _invalid_for(k2, payload):
                return k2, cat, payload
        self.gave_up += 1
        return None

    def _copy(self, key: str, cat: str) -> bytes | None:
        with self._lock:
            held = list(self.captured.get(key, ()))
            newest = self.newest_seq
        if not held:
            return None
        if cat == "duplicate":
            return held[-1][1]
        old = [p for s, p in held if s <= newest - REPLAY_AGE]
        return self.rng.choice(old) if old else None

    def _base(self, key: str) -> dict:
        kind = self.kind_of[key]
        controller = parse_key(key)[1] if kind == "plan" else None
        if controller not in CONTROLLERS:
            controller = SUBSYSTEM_NAMES[0]
        with self._lock:
            seq = self.newest_seq
        return _template(kind, seq, controller)

    def _invalid(self, key: str, cat: str) -> tuple[str, bytes]:
        """(key, payload) of category cat; the key may change (unknown controllers)."""
        kind = self.kind_of[key]
        msg = self._base(key)
        msg["stamp_ns"] = time.time_ns()
        mutate = self._MUTATIONS.get(cat)
        if mutate is None:
            raise KeyError(cat)
        return mutate(self, key, kind, msg)

    # -- one mutation per category of INVALID: (key, kind, valid msg) -> (key, payload) ----
    def _broken_json(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """Not JSON: cut short, random bytes, a BOM, deep unclosed arrays, quotes, a tail."""
        rng = self.rng
        text = json.dumps(msg).encode()
        choice = rng.randrange(6)
        if choice == 0:
            return key, text[: rng.randrange(1, max(2, len(text) - 1))]
        if choice == 1:
            return key, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if choice == 2:
            return key, b"\xff\xfe" + text
        if choice == 3:  # nested arrays, unclosed, up to MAX_DEPTH deep
            return key, b"[" * rng.randrange(1, MAX_DEPTH)
        if choice == 4:
            return key, text.replace(b'"', b"'")
        return key, text + b"}garbage"

    def _wrong_types(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """One field (or one element of a vector or matrix) of the wrong type, or a message
        that is not an object."""
        rng = self.rng
        field, shape = rng.choice(
            _NUMERIC[kind]
            + [
                (f, "other")
                for f in ("final", "controller", "source", "status", "target")
                if f in msg
            ]
        )
        bad = rng.choice([True, False, None, "1.0", {"a": 1}, [1, 2], "x"])
        if (
            shape == "vector"
            and isinstance(msg.get(field), list)
            and msg[field]
            and not isinstance(msg[field][0], list)
        ):
            v = list(msg[field])
            v[rng.randrange(len(v))] = rng.choice([True, False, None, "1.0", [1.0]])
            msg[field] = v
        elif shape == "matrix" and msg.get(field):
            rows = [list(r) for r in msg[field]]
            r = rng.randrange(len(rows))
            rows[r][rng.randrange(len(rows[r]))] = rng.choice([True, False, None, "0.5"])
            msg[field] = rows
        else:
            msg[field] = bad
        if rng.random() < 0.1:
            return key, json.dumps(rng.choice([[msg], "state", 42, None, True])).encode()
        return key, json.dumps(msg).encode()

    def _wrong_lengths(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """A vector or matrix (or a matrix row) too short or too long, sometimes with a field
        missing; on ``event``, a text over its limit."""
        rng = self.rng
        choices = [f for f, s in _NUMERIC[kind] if s in ("vector", "matrix")]
        if kind == "event":
            msg["text"] = "x" * rng.randrange(4097, 6000)
            return key, json.dumps(msg).encode()
        field = rng.choice(choices)
        v = msg[field]
        if rng.random() < 0.5 and isinstance(v[0], list):
            rows = [list(r) for r in v]
            r = rng.randrange(len(rows))
            rows[r] = rows[r][:-1] if rng.random() < 0.5 else rows[r] + [0.0]
            msg[field] = rows
        elif isinstance(v[0], list):
            msg[field] = [] if field == "u" else [[0.0] * rng.choice((1, 11, 13))] * len(v)
        else:
            msg[field] = [] if rng.random() < 0.3 else (v[:-1] if rng.random() < 0.5 else v + [0.0])
        if rng.random() < 0.1:  # a field missing
            msg.pop(rng.choice([f for f in msg if f not in ("stamp_ns",)]))
        return key, json.dumps(msg).encode()

    def _non_finite(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """NaN, +-Infinity or an overflowing literal in one numeric field or element."""
        rng = self.rng
        token = rng.choice(["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
        field, shape = rng.choice(_NUMERIC[kind])
        marker = "__NONFINITE__"
        if (
            shape == "vector"
            and isinstance(msg[field], list)
            and not isinstance(msg[field][0], list)
        ):
            v = list(msg[field])
            v[rng.randrange(len(v))] = marker
            msg[field] = v
        elif shape == "matrix":
            rows = [list(r) for r in msg[field]]
            r = rng.randrange(len(rows))
            rows[r][rng.randrange(len(rows[r]))] = marker
            msg[field] = rows
        else:
            msg[field] = marker
        return key, json.dumps(msg).replace(f'"{marker}"', token).encode()

    def _beyond_limits(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """One value of _BEYOND: well-formed, but past its field's limit."""
        rng = self.rng
        field, index, value = rng.choice(_BEYOND[kind])
        if index is None:
            msg[field] = value
        elif isinstance(msg[field][0], list):
            rows = [list(r) for r in msg[field]]
            rows[rng.randrange(len(rows))][index % len(rows[0])] = value
            msg[field] = rows
        else:
            v = list(msg[field])
            v[index % len(v)] = value
            msg[field] = v
        return key, json.dumps(msg).encode()

    def _bad_time(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """A ``t`` that is not ``seq * DT``."""
        msg["t"] = msg["seq"] * DT + self.rng.choice([0.05, -0.05, 1.0, 1e3])
        return key, json.dumps(msg).encode()

    def _unknown_controller(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """A plan from a controller that is not one: on its key, or naming it, or both."""
        rng = self.rng
        name = rng.choice(UNKNOWN_NAMES)
        choice = rng.randrange(3)
        if choice == 0:  # on its own key, naming itself
            key = self.keys.plan(name)
            msg["controller"] = name
        elif choice == 1:  # on an unknown key, naming a real controller
            key = self.keys.plan(name)
        else:  # on a real controller's key, naming an unknown one
            msg["controller"] = name
        return key, json.dumps(msg).encode()

    def _heavy_payload(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """Valid JSON under the size cap: a vector of thousands of numbers where a few belong;
        made once per key, so that the flooder's own cost stays small."""
        if key not in self._heavy:
            field = next(f for f, shape in _NUMERIC[kind] if shape in ("vector", "matrix"))
            msg[field] = [0.5] * max(1, (self.heavy_bytes - 400) // 4)
            self._heavy[key] = json.dumps(msg, separators=(",", ":")).encode()
        return key, self._heavy[key]

    def _large_payload(self, key: str, kind: str, msg: dict) -> tuple[str, bytes]:
        """About large_bytes: a padded message without its seq, a long array, or random bytes."""
        rng = self.rng
        pad = self.large_bytes - 200
        choice = rng.randrange(3)
        if choice == 0:
            msg["status" if kind == "plan" else "junk"] = "x" * pad
            msg.pop("seq", None)  # invalid even under a cap that allows it
            return key, json.dumps(msg).encode()
        if choice == 1:
            return key, b"[" + b"0.5," * (pad // 4) + b"true]"
        return key, bytes(rng.randrange(256) for _ in range(256)) * (pad // 256)

    #: the mutation of each category of INVALID
    _MUTATIONS = {
        "broken_json": _broken_json,
        "wrong_types": _wrong_types,
        "wrong_lengths": _wrong_lengths,
        "non_finite": _non_finite,
        "beyond_limits": _beyond_limits,
        "bad_time": _bad_time,
        "unknown_controller": _unknown_controller,
        "heavy": _heavy_payload,
        "large": _large_payload,
    }

    def record(self, key: str, cat: str, payload: bytes) -> None:
        self.sent[key][cat] += 1
        self.digests[key].append(hashlib.sha256(payload).hexdigest())

    def report(self) -> dict:
        sent = {k: dict(sorted(v.items())) for k, v in sorted(self.sent.items())}
        by_cat: dict[str, int] = defaultdict(int)
        for v in sent.values():
            for c, n in v.items():
                by_cat[c] += n
        return {
            "sent": sent,
            "by_category": dict(sorted(by_cat.items())),
            "total": sum(by_cat.values()),
            "invalid_by_key": {
                k: sum(n for c, n in v.items() if c in INVALID) for k, v in sent.items()
            },
            "copies_by_key": {
                k: sum(n for c, n in v.items() if c in COPIES) for k, v in sent.items()
            },
            "gave_up": self.gave_up,
            "digests": {k: v for k, v in sorted(self.digests.items())},
        }


def _invalid_for(key: str, payload: bytes) -> bool:
    """Whether every process that decodes payload on key must reject it."""
    try:
        decode_on_key(key, payload)
    except MessageError:
        return True
    return False


def _publish_for(cfg, fz: Fuzzer, publisher) -> None:
    """Send fz's garbage for cfg.duration s, each size at its own rate (large first, then
    heavy, then small when several are due), through publisher(key)."""
    t0 = time.monotonic()
    end = t0 + cfg.duration
    sent = {"large": 0, "heavy": 0, "small": 0}
    rates = {"large": cfg.large_rate, "heavy": cfg.heavy_rate, "small": cfg.rate}
    while True:
        now = time.monotonic()
        if now >= end:
            break
        due = [kind for kind, n in sent.items() if n < (now - t0) * rates[kind]]
        if due:
            sent[due[0]] += 1
            got = fz.draw(large=due[0] == "large", heavy=due[0] == "heavy")
        else:
            nxt = min([t0 + n / rates[kind] for kind, n in sent.items() if rates[kind] > 0] + [end])
            time.sleep(max(0.0, nxt - time.monotonic()))
            continue
        if got is None:
            continue
        key, cat, payload = got
        publisher(key).put(payload)
        fz.record(key, cat, payload)


def _settings(cfg) -> dict:
    """The run's settings, as the report gives them beside the counts."""
    return dict(
        robot=cfg.robot,
        seed=cfg.seed,
        duration_s=cfg.duration,
        rate=cfg.rate,
        large_rate=cfg.large_rate,
        large_bytes=cfg.large_bytes,
        heavy_rate=cfg.heavy_rate,
        heavy_bytes=cfg.heavy_bytes,
    )


def run(cfg) -> dict:
    fz = Fuzzer(cfg.robot, cfg.seed, cfg.large_bytes, cfg.heavy_bytes)
    conf = make_config((), cfg.connect, cfg.zenoh_config, cfg.mode)
    import zenoh  # only the process needs it

    with open_session(conf) as session:
        subs, pubs = [], {}
        try:
            for key in (fz.keys.state, fz.keys.reference, fz.keys.plan_any, fz.keys.round_any):
                subs.append(
                    session.declare_subscriber(
                        key, fz.on_sample, allowed_origin=zenoh.Locality.REMOTE
                    )
                )

            def publisher(key):
                if key not in pubs:
                    pubs[key] = session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK
                    )
                return pubs[key]

            _publish_for(cfg, fz, publisher)
            time.sleep(LINGER_S)  # what is queued goes out before the session closes: exact counts
        finally:
            for s in subs:
                s.undeclare()
            for p in pubs.values():
                p.undeclare()
    out = fz.report()
    out.update(_settings(cfg))
    return out


def format_report(rep: dict) -> str:
    cats = [c for c in CATEGORIES if c in rep["by_category"]]
    width = max([len(k) for k in rep["sent"]] + [3])
    lines = [f"{'key':<{width}}  " + "  ".join(f"{c:>{max(len(c), 4)}}" for c in cats) + "   total"]
    for key, v in rep["sent"].items():
        lines.append(
            f"{key:<{width}}  "
            + "  ".join(f"{v.get(c, 0):>{max(len(c), 4)}}" for c in cats)
            + f"  {sum(v.values()):>6}"
        )
    lines.append(
        f"{'all':<{width}}  "
        + "  ".join(f"{rep['by_category'][c]:>{max(len(c), 4)}}" for c in cats)
        + f"  {rep['total']:>6}"
    )
    lines.append(
        f"sent {rep['total']} messages in {rep['duration_s']:g} s (seed {rep['seed']}); "
        f"every one but the {sum(rep['copies_by_key'].values())} replays and duplicates "
        "is invalid for its key"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = build_parser()
    cfg = ap.parse_args(argv)
    check_args(ap, cfg)
    try:
        rep = run(cfg)
    except ValueError as exc:  # a bad endpoint, no router there
        print(f"bench.fuzz: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(format_report(rep), flush=True)
    if cfg.json:
        with open(cfg.json, "w") as fh:
            json.dump(rep, fh, indent=1)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
