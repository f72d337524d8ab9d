"""Hostile and malformed input on the bus (docs/failures.md, "Hostile and malformed input").

Property-based (Hypothesis): every decoder raises MessageError and nothing else, on any
bytes and on mutated valid messages; valid messages round-trip; the plant's and the agents'
callbacks never raise, and each message is either filed or counted once as rejected.
Unit tests of the replay rules, the counting events, the recorder's oversize handling and
the summary. One end-to-end test: bench.fuzz publishes garbage on every key of a real
realtime run for 14 s through the run's --listen endpoint."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import orjson
import pytest
from background import scenario
from e2e import ONCE_ON_PATH_MAX_M, ROOT, load_summary, missed_deadlines, path_errors
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.io import AgentIO
from analysis.summary import format_table, rejected_messages, summarise
from bench import load as load_bench
from common.bus import messages as M
from common.bus.keys import CONTROLLERS, Keys
from common.bus.messages import EVENT, PATH, PLAN, STATE, THRUST, TYPES, MessageError, decode_on_key
from common.bus.rejections import RejectionCounts, RejectionReporter
from common.bus.transport import Inbox
from common.control import registry
from common.model.params import DT, RobotParams
from common.recording.mcap_io import McapRecorderWriter, read_recording
from plant.book import PlanBook
from recorder.core import RECORD_HEAD_BYTES, Recorder

KEYS = Keys("rov0")
N = 6
P = RobotParams()
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class Payload(bytes):
    """A payload as Zenoh hands it over (``ZBytes``: len, bytes(), to_bytes())."""

    def to_bytes(self) -> bytes:
        return bytes(self)


class Sample:
    """What a Zenoh callback gets: key_expr and payload."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr = key
        self.payload = Payload(payload)


# -- valid messages ---------------------------------------------------------------------------
STAMP = 1_700_000_000_000_000_000


def state(k: int, final: bool = False, **kw) -> dict:
    eta = [0.5, 0.01 * k, 0.1, 0.0, 0.0, 0.02 * k]
    return {
        "seq": k,
        "t": k * DT,
        "stamp_ns": STAMP,
        "eta": eta,
        "nu": [0.1, 0, 0, 0, 0, 0.01],
        "eta_ref": eta,
        "nu_ref": [0.1, 0, 0, 0, 0, 0],
        "final": final,
        **kw,
    }


def reference(k: int) -> dict:
    return {
        "seq": k,
        "t": k * DT,
        "stamp_ns": STAMP,
        "target": "feasible",
        "x_ref": [[0.5, 0, 0.1, 0, 0, 0, 0.1, 0, 0, 0, 0, 0]] * (N + 1),
        "u_ref": [[1.0, 0, 0, 0, 0]] * N,
    }


def plan(
    k: int, controller: str = "heave", rnd: int = 2, final: bool = True, u=None, **extra
) -> dict:
    if u is None:
        u = (
            [[0.5] * 5] * N
            if controller == "cmpc"
            else [0.5] * 5
            if controller == "bsc"
            else [0.5] * N
        )
    return {
        "seq": k,
        "t": k * DT,
        "stamp_ns": STAMP,
        "controller": controller,
        "round": rnd,
        "final": final,
        "u": u,
        "x_pred": [[0.0] * 12] * (N + 1),
        "solve_ms": 0.2,
        "status": "ok",
        "iterations": 2,
        "peer_seq": {"surge": k - 1},
        "stale": False,
        **extra,
    }


def thrust(k: int) -> dict:
    return {
        "seq": k,
        "t": k * DT,
        "stamp_ns": STAMP,
        "u_cmd": [1.0, 0, 0, 0, 0],
        "thrusts": [0.5, 0.5, 0, 0, 0],
        "tau": [1.0, 0, 0, 0, 0, 0],
        "disturbance": [0.0] * 6,
        "saturated": False,
        "state_stamp_ns": 1,
        "plans_in_ns": 2,
        "deadline_miss": {},
    }


def event(kind: str = "started", source: str = "plant") -> dict:
    return {
        "seq": 0,
        "t": 0.0,
        "stamp_ns": STAMP,
        "source": source,
        "level": "info",
        "kind": kind,
        "text": "x",
    }


def path() -> dict:
    return {
        "seq": 0,
        "t": 0.0,
        "stamp_ns": STAMP,
        "points": [[0.5, 0, 0], [0.5, 0.1, 0]],
        "target_points": [[0.5, 0, 0], [0.5, 0.1, 0]],
        "dt": DT,
    }


def target(k: int) -> dict:
    return {
        "seq": k,
        "t": k * DT,
        "stamp_ns": STAMP,
        "window": 1,
        "reason": "ahead",
        "status": "Solve_Succeeded",
        "target": "feasible",
        "kept": 2,
        "x": [[0.5] + [0.0] * 11] * 3,
        "u": [[0.0] * 5] * 2,
        "eta_ref": [[0.5] + [0.0] * 5] * 3,
        "nu_ref": [[0.0] * 6] * 3,
        "solve_ms": 400.0,
    }


def path_request() -> dict:
    return {
        "seq": 1,
        "t": 0.0,
        "stamp_ns": STAMP,
        "points": [[0.0, 0.5, 0, 0], [0.1, 0.5, 0.01, 0], [0.2, 0.5, 0.02, 0], [0.3, 0.5, 0.03, 0]],
    }


VALID = {
    "state": state(3),
    "reference": reference(3),
    # a combined round's message: its cost and best response too
    "plan": plan(3, final=False, cost=1.5, response={"heave": [0.5] * N, "roll": [-0.1] * N}),
    "thrust": thrust(3),
    "event": event(),
    "path": path(),
    "target": target(3),
    "target_check": {"seq": 3, "t": 0.3, "stamp_ns": STAMP, "window": -1},
    "path_request": path_request(),
    "heartbeat": {"seq": 5, "t": 0.0, "stamp_ns": STAMP, "role": "surge", "loop_age_s": 0.1},
    "run": {
        "seq": 2,
        "t": 0.0,
        "stamp_ns": STAMP,
        "config": {"horizon": 6},
        "remote": ["yaw"],
        "ends": False,
    },
}
KEY_OF = {
    "state": KEYS.state,
    "truth": KEYS.truth,
    "measurement": KEYS.measurement,
    "reference": KEYS.reference,
    "plan": KEYS.plan("heave"),
    "thrust": KEYS.thrust,
    "event": KEYS.event("plant"),
    "path": KEYS.path,
    "target": KEYS.target,
    "target_check": KEYS.target_check,
    "path_request": KEYS.path_request,
    "heartbeat": KEYS.heartbeat("surge"),
    "run": KEYS.run,
}

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda c: st.lists(c, max_size=8) | st.dictionaries(st.text(max_size=10), c, max_size=6),
    max_leaves=30,
)
#: what a valid message's free-form field (event data) may hold: JSON that encodes (finite,
#: integers within 64 bits: an encoder refuses more, MessageError then)
encodable_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda c: st.lists(c, max_size=8) | st.dictionaries(st.text(max_size=10), c, max_size=6),
    max_leaves=30,
)


def dumps(v) -> bytes:
    """JSON text of v, NaN and infinities as the tokens a hostile sender may write."""
    return json.dumps(v).encode()


# -- decoders: MessageError only ----------------------------------------------------------------
@FAST
@given(st.binary(max_size=400), st.sampled_from(sorted(TYPES)))
def test_decoders_raise_only_message_error_on_any_bytes(data, name):
    for fn in (lambda: TYPES[name].decode(data), lambda: decode_on_key(KEY_OF[name], data)):
        try:
            fn()
        except MessageError as exc:
            assert exc.reason in M.REASONS and "\n" not in str(exc)


@FAST
@given(json_values, st.sampled_from(sorted(TYPES)))
def test_decoders_raise_only_message_error_on_any_json(value, name):
    try:
        TYPES[name].decode(dumps(value))
    except MessageError as exc:
        assert exc.reason in M.REASONS


@st.composite
def mutated(draw):
    """A valid message with one field replaced, removed, or one array entry changed."""
    name = draw(st.sampled_from(sorted(VALID)))
    msg = json.loads(json.dumps(VALID[name]))
    msg["stamp_ns"] = 1_700_000_000_000_000_000
    field = draw(st.sampled_from(sorted(msg)))
    how = draw(st.sampled_from(["replace", "remove", "entry"]))
    if how == "remove":
        del msg[field]
    elif how == "entry" and isinstance(msg[field], list) and msg[field]:
        v = msg[field]
        i = draw(st.integers(0, len(v) - 1))
        if isinstance(v[i], list) and v[i]:
            v[i][draw(st.integers(0, len(v[i]) - 1))] = draw(json_values)
        else:
            v[i] = draw(json_values)
    else:
        msg[field] = draw(json_values)
    return name, msg


@FAST
@given(mutated())
def test_mutated_messages_are_rejected_or_valid_never_a_crash(case):
    name, msg = case
    mtype = TYPES[name]
    try:
        out = mtype.decode(dumps(msg))
    except MessageError as exc:
        assert exc.reason in M.REASONS
        return
    assert orjson.loads(mtype.encode(out)) == out  # what is accepted round-trips


finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)


@st.composite
def valid_messages(draw):
    name = draw(st.sampled_from(["state", "reference", "plan", "thrust", "event", "path"]))
    k = draw(st.integers(0, 10**6))
    stamp = draw(st.integers(0, 2**64 - 1))

    def vec(n, b):
        return draw(st.lists(st.floats(-b, b, allow_nan=False), min_size=n, max_size=n))

    if name == "state":
        msg = {
            "seq": k,
            "t": k * DT,
            "eta": vec(3, 1e3) + vec(2, 1.4) + vec(1, 1e3),
            "nu": vec(6, 50),
            "eta_ref": vec(6, 1.4),
            "nu_ref": vec(6, 50),
            "final": draw(st.booleans()),
        }
    elif name == "reference":
        msg = {
            "seq": k,
            "t": k * DT,
            "target": draw(st.text(max_size=20)),
            "x_ref": [vec(12, 1.4) for _ in range(N + 1)],
            "u_ref": [vec(5, 100) for _ in range(N)],
        }
    elif name == "plan":
        c = draw(st.sampled_from(CONTROLLERS))
        ctrl = registry.controller(c)
        shape = ctrl.plan_shape(N)
        bound = [M.TAU_MAX[j] for j in ctrl.inputs]
        u = vec(shape[0], bound[0]) if len(shape) == 1 and len(ctrl.inputs) == 1 else None
        if u is None:  # several inputs: one sample or N of them, each within its limits

            def row():
                return [draw(st.floats(-b, b)) for b in bound]

            u = row() if len(shape) == 1 else [row() for _ in range(N)]
        msg = {
            "seq": k,
            "t": k * DT,
            "controller": c,
            "round": draw(st.integers(0, 999)),
            "final": draw(st.booleans()),
            "u": u,
            "x_pred": [vec(12, 1e6) for _ in range(N + 1)],
            "solve_ms": draw(finite),
            "status": draw(st.text(max_size=30)),
            "iterations": draw(st.integers(0, 100)),
            "peer_seq": draw(
                st.dictionaries(st.sampled_from(CONTROLLERS), st.integers(-1, 10**6), max_size=4)
            ),
            "stale": draw(st.booleans()),
        }
    elif name == "thrust":
        msg = {
            "seq": k,
            "t": k * DT,
            "u_cmd": [draw(st.floats(-m, m)) for m in M.TAU_MAX],
            "thrusts": [draw(st.floats(-m, m)) for m in M.THRUST_MAX],
            "tau": vec(6, 1e3),
            "disturbance": vec(6, 10),
            "saturated": draw(st.booleans()),
            "state_stamp_ns": draw(st.integers(-(2**63), 2**63)),
            "plans_in_ns": draw(st.integers(0, 2**63)),
            "deadline_miss": draw(st.dictionaries(st.sampled_from(CONTROLLERS), st.just(1))),
        }
    elif name == "event":
        msg = {
            "seq": k,
            "t": draw(finite),
            "source": draw(st.text(max_size=20)),
            "level": draw(st.sampled_from(["info", "warning", "error"])),
            "kind": draw(st.text(max_size=20)),
            "text": draw(st.text(max_size=200)),
            "data": draw(encodable_values),
        }
    else:
        pts = draw(st.lists(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), max_size=50))
        msg = {
            "seq": k,
            "t": draw(finite),
            "points": pts,
            "target_points": pts[::-1],
            "dt": draw(st.floats(1e-3, 10)),
        }
    msg["stamp_ns"] = stamp
    return name, msg


def _non_finite(v) -> bool:
    if isinstance(v, float):
        return not math.isfinite(v)
    if isinstance(v, list):
        return any(_non_finite(x) for x in v)
    if isinstance(v, dict):
        return any(_non_finite(x) for x in v.values())
    return False


@FAST
@given(valid_messages())
def test_valid_messages_round_trip(case):
    name, msg = case
    mtype = TYPES[name]
    assert mtype.decode(mtype.encode(msg)) == msg


def test_an_unencodable_message_is_a_message_error():
    """An integer beyond 64 bits in a free-form field: refused with MessageError (a
    process's event then is not sent), never a TypeError."""
    with pytest.raises(MessageError) as info:
        EVENT.encode(
            {
                "seq": 0,
                "t": 0.0,
                "source": "x",
                "level": "info",
                "kind": "k",
                "text": "",
                "data": 2**64,
            }
        )
    assert info.value.reason == M.TYPE


# -- the short-list check against NumPy's --------------------------------------------------

_ENTRY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.lists(st.floats(), max_size=2),
)
_BOUND = st.one_of(
    st.none(),
    st.floats(min_value=0.0, max_value=1e6),
    st.sampled_from([M.STATE_BOUND[:6], M.STATE_BOUND[6:], M.TAU_MAX, (1.0,) * 3]),
)


def _outcome(check, *args):
    try:
        return ("ok", check(*args))
    except MessageError as exc:
        return ("rejected", exc.reason)


@settings(max_examples=400, deadline=None)
@given(
    st.one_of(
        st.lists(_ENTRY, max_size=8), *(st.lists(_ENTRY, min_size=n, max_size=n) for n in (3, 6))
    ),
    _BOUND,
)
def test_a_short_list_is_checked_in_python_as_numpy_checks_it(values, bound):
    """Lists of at most ``SHORT_LIST`` numbers are checked in Python (NumPy's per-call cost
    was most of a state's check): the same verdict and reason as NumPy's check, for any
    entries (bools, huge ints, NaN, strings, nested lists) and any bound, vectors and
    ``number_array`` alike."""
    if bound is not None and np.ndim(bound) == 1 and len(bound) not in (1, len(values)):
        return  # a bound of another length than the list: a declaration error, not input
    where = "test.v"
    fast_vector = _outcome(M._check_numbers, where, values, values, bound)
    fast_array = _outcome(M.number_array, where, values, (len(values),), bound)
    short, M.SHORT_LIST = M.SHORT_LIST, -1  # every list through NumPy
    try:
        slow_vector = _outcome(M._check_numbers, where, values, values, bound)
        slow_array = _outcome(M.number_array, where, values, (len(values),), bound)
    finally:
        M.SHORT_LIST = short
    assert fast_vector == slow_vector
    assert fast_array[0] == slow_array[0]
    if fast_array[0] == "ok":
        np.testing.assert_array_equal(fast_array[1], slow_array[1])
    else:
        assert fast_array[1] == slow_array[1]


# -- reasons, one example each --------------------------------------------------------------
def reason_of(key: str, payload: bytes) -> str:
    with pytest.raises(MessageError) as info:
        decode_on_key(key, payload)
    return info.value.reason


def test_each_kind_of_garbage_has_its_reason():
    s = state(3)
    assert reason_of(KEYS.state, b"{") == M.JSON
    assert reason_of(KEYS.state, b"\xff\xfe{}") == M.JSON
    assert reason_of(KEYS.state, dumps(s).replace(b"0.5", b"NaN", 1)) == M.NON_FINITE
    assert reason_of(KEYS.state, dumps(s).replace(b"0.5", b"-Infinity", 1)) == M.NON_FINITE
    assert reason_of(KEYS.state, dumps(s).replace(b"0.5", b"1e400", 1)) == M.NON_FINITE
    assert reason_of(KEYS.state, b" " * (M.MAX_PAYLOAD_BYTES + 1)) == M.OVERSIZE
    assert reason_of(KEYS.state, dumps({**s, "eta": [True, 0, 0.1, 0, 0, 0]})) == M.TYPE  # not 1.0
    assert (
        reason_of(KEYS.reference, dumps({**reference(3), "x_ref": [[0.0] * 11 + [False]] * 7}))
        == M.TYPE
    )
    assert reason_of(KEYS.state, dumps({**s, "eta": [0.5] * 5})) == M.SHAPE
    assert (
        reason_of(KEYS.state, dumps({**s, "eta": [0.5, 0, 0, 2.0, 0, 0]})) == M.LIMIT
    )  # roll beyond the domain
    assert reason_of(KEYS.state, dumps({**s, "seq": -1, "t": -0.1})) == M.LIMIT
    assert reason_of(KEYS.state, dumps({**s, "t": 0.35})) == M.TIME
    assert reason_of(KEYS.state, dumps([s])) == M.SCHEMA
    assert reason_of(KEYS.thrust, dumps({**thrust(3), "thrusts": [46.0, 0, 0, 0, 0]})) == M.LIMIT
    assert reason_of(KEYS.thrust, dumps({**thrust(3), "u_cmd": [8.5, 0, 0, 0, 0]})) == M.LIMIT
    assert reason_of(KEYS.plan("surge"), dumps(plan(3, "surge", u=[8.1] * N))) == M.LIMIT
    assert (
        reason_of(KEYS.plan("heave"), dumps(plan(3, "heave", u=[9.9, True, 0, 0, 0, 0]))) == M.TYPE
    )
    assert reason_of(KEYS.plan("fuzz"), dumps(plan(3, "heave"))) == M.UNKNOWN_CONTROLLER
    assert reason_of(KEYS.plan("heave"), dumps(plan(3, "fuzz"))) == M.UNKNOWN_CONTROLLER
    assert reason_of(KEYS.plan("roll"), dumps(plan(3, "heave"))) == M.KEY_MISMATCH
    # the path of a long run is within its own cap; a 120 s path is well inside it
    long_path = {
        **path(),
        "points": [[0.123456789012345, -1.23456789012345, 12.3456789012345]] * 1201,
    }
    long_path["target_points"] = long_path["points"]
    assert len(PATH.encode(long_path)) < M.MAX_PATH_PAYLOAD_BYTES // 8
    assert decode_on_key(KEYS.path, PATH.encode(long_path))["seq"] == 0


# -- the plant's PlanBook ---------------------------------------------------------------------
def book() -> PlanBook:
    return PlanBook(Inbox(), ["surge", "heave", "roll", "pitch", "yaw"], N, P.tau_max)


def total(inbox: Inbox) -> int:
    return inbox.rejections()["total"]


@FAST
@given(
    st.one_of(st.binary(max_size=300), mutated().map(lambda c: dumps(c[1]))),
    st.sampled_from(["heave", "surge", "cmpc", "fuzz"]),
)
def test_plan_book_never_raises_and_files_or_counts_once(payload, name):
    b = book()
    before = total(b.inbox)
    b.on_plan(Sample(KEYS.plan(name), payload))
    counted = total(b.inbox) - before
    filed = [s for s in b.inbox._items if s[0] == "seen"]
    assert counted + len(filed) == 1


def test_plan_book_replays_duplicates_and_the_future():
    b = book()

    def send(m, name=None):
        return b.on_plan(Sample(KEYS.plan(name or m["controller"]), PLAN.encode(m)))

    b.complete(5)  # the plant is at step 5
    send(plan(5, "heave"))
    assert b.inbox.get(("plan", 5, "heave")) is not None
    send(plan(5, "heave"))  # the same slot again: the first one stays
    send(plan(5, "heave", rnd=1, final=True))  # a second final plan for (5, heave)
    send(plan(3, "heave"))  # older than step 4
    send(plan(4, "surge"))  # the step before: fine (a late plan)
    send(plan(6, "surge"))  # the next step: fine (the plant is about to ask for it)
    send(plan(7, "surge"))  # no agent can be there yet
    send(plan(5, "cmpc"))  # not in this run
    send(plan(5, "surge", u=[0.5] * (N + 1)))  # another horizon
    r = b.inbox.rejections()
    assert r["by_reason"] == {
        M.DUPLICATE: 2,
        M.STALE_SEQ: 1,
        M.FUTURE_SEQ: 1,
        M.UNKNOWN_CONTROLLER: 1,
        M.SHAPE: 1,
    }
    assert r["total"] == 6 and r["by_key"] == {
        KEYS.plan("heave"): 3,
        KEYS.plan("surge"): 2,
        KEYS.plan("cmpc"): 1,
    }
    assert b.inbox.get(("plan", 5, "heave"))["round"] == 2  # the first one won
    assert b.inbox.get(("plan", 4, "surge")) and b.inbox.get(("plan", 6, "surge"))
    send({**plan(5, "yaw"), "resent": True})
    send({**plan(5, "yaw"), "resent": True})  # the sender's own re-send: not counted
    assert total(b.inbox) == 6


def test_a_copy_that_comes_between_two_steps_is_counted():
    """A copy of a plan that comes after the plant applied step 5 but before it asks for
    step 6 (it waits for the next tick: most of a realtime period, longer on a slow
    machine) is a duplicate, never filed as new."""
    b = book()
    send = lambda m: b.on_plan(Sample(KEYS.plan(m["controller"]), PLAN.encode(m)))  # noqa: E731
    b.complete(5)
    send(plan(4, "surge"))
    send(plan(5, "surge"))
    b.step_done(5)  # applied; the next tick has not come
    send(plan(4, "surge"))
    send(plan(5, "surge"))
    assert b.inbox.rejections()["by_reason"] == {M.DUPLICATE: 2}
    b.complete(6)  # the next tick: step 4 is stale now, step 5 a late duplicate
    send(plan(4, "surge"))
    send(plan(5, "surge"))
    assert b.inbox.rejections()["by_reason"] == {M.DUPLICATE: 3, M.STALE_SEQ: 1}


def test_plan_book_checks_the_horizon_and_limits_of_each_controller():
    b = PlanBook(Inbox(), ["cmpc"], N, P.tau_max)
    b.on_plan(Sample(KEYS.plan("cmpc"), PLAN.encode(plan(0, "cmpc"))))
    b.on_plan(
        Sample(KEYS.plan("cmpc"), PLAN.encode(plan(0, "cmpc", rnd=1, u=[[0.5] * 5] * (N - 1))))
    )
    assert b.inbox.get(("plan", 0, "cmpc")) is not None and b.inbox.rejections()["by_reason"] == {
        M.SHAPE: 1
    }


# -- the agents' AgentIO -------------------------------------------------------------------------
def agent(name: str = "surge") -> AgentIO:
    return AgentIO(name, Inbox(latest_order=lambda p: (p.seq, p.round)), N)


CALLBACKS = {
    "state": (KEYS.state, "on_state"),
    "reference": (KEYS.reference, "on_reference"),
    "plan": (KEYS.plan("heave"), "on_plan"),
    "event": (KEYS.event("plant"), "on_event"),
}


@FAST
@given(
    st.sampled_from(sorted(CALLBACKS)),
    st.one_of(
        st.binary(max_size=300),
        mutated().map(lambda c: dumps(c[1])),
        valid_messages().map(lambda c: dumps(c[1])),
    ),
)
def test_agent_callbacks_never_raise_and_file_or_count_once(which, payload):
    io = agent()
    key, cb = CALLBACKS[which]
    getattr(io, cb)(Sample(key, payload))
    counted = total(io.inbox)
    filed = len(io.inbox._items)
    if which == "event":  # events are not filed: valid ones are taken, the rest counted
        valid = True
        try:
            decode_on_key(key, payload)  # an event's source is its key's
        except MessageError:
            valid = False
        assert counted == (0 if valid else 1)
    else:
        assert counted + filed == 1


def test_agent_replays_duplicates_restart_and_resends():
    io = agent("surge")

    def put(key, m):
        return getattr(io, CALLBACKS[key][1])(
            Sample(
                KEYS.plan(m["controller"]) if key == "plan" else CALLBACKS[key][0],
                TYPES[key].encode(m),
            )
        )

    for k in range(6):
        put("reference", reference(k))
        put("state", state(k))
    assert io.newest == 5
    put("state", state(5))  # duplicate
    put("state", state(2))  # replay of an old one
    put("state", state(4))  # the step before: held already, a duplicate
    put("reference", reference(1))  # stale
    put(
        "state", {**state(5), "resent": True}
    )  # the plant's own re-send: filed as a re-send, not counted
    assert io.inbox.get(("resent", 5)) is not None
    put("plan", plan(5, "heave"))
    put("plan", plan(5, "heave"))  # duplicate
    put("plan", plan(3, "heave"))  # stale
    put("plan", plan(8, "heave"))  # further ahead than any peer can be
    put("plan", plan(5, "surge"))  # from itself: someone else's
    put("plan", plan(5, "cmpc"))  # not a peer
    put("plan", plan(5, "roll", u=[0.5] * (N - 1)))  # another horizon
    r = io.inbox.rejections()
    assert r["by_reason"] == {
        M.DUPLICATE: 3,
        M.STALE_SEQ: 3,
        M.FUTURE_SEQ: 1,
        M.UNKNOWN_CONTROLLER: 2,
        M.SHAPE: 1,
    }
    # a restarted agent starts from scratch: it takes the current state, whatever its seq
    fresh = agent("surge")
    fresh.on_state(Sample(KEYS.state, STATE.encode(state(250))))
    fresh.on_plan(Sample(KEYS.plan("heave"), PLAN.encode(plan(249, "heave"))))
    assert (
        fresh.inbox.get(("state", 250))
        and fresh.inbox.get(("plan", 249, 2, "heave"))
        and total(fresh.inbox) == 0
    )


def test_a_realtime_agent_that_skips_steps_keeps_taking_new_states():
    io = agent("yaw")
    for k in (0, 1, 5, 9, 10):  # it was busy: states 2..4 and 6..8 came while it solved
        io.on_state(Sample(KEYS.state, STATE.encode(state(k))))
    assert total(io.inbox) == 0 and io.newest == 10


# -- counting events -------------------------------------------------------------------------------
class FakeNode:
    def __init__(self):
        self.keys = KEYS
        self.role = "surge"
        self.events = []

    def publisher(self, key):
        return None

    def event(self, kind, text, level="info", seq=0, t=0.0, data=None, stderr=True):
        self.events.append(
            {
                "kind": kind,
                "text": text,
                "level": level,
                "seq": seq,
                "data": json.loads(json.dumps(data)),
            }
        )


def test_rejection_events_are_cumulative_rate_limited_and_final():
    node, inbox = FakeNode(), Inbox()
    rep = RejectionReporter(node, inbox.rejections, interval_s=0.2)
    try:
        time.sleep(0.3)
        assert node.events == []  # nothing rejected: nothing said
        for _ in range(50):
            inbox.reject(M.JSON, KEYS.state)
        time.sleep(0.5)
        n = len(node.events)
        assert 1 <= n <= 3 and node.events[-1]["data"] == {
            "total": 50,
            "by_reason": {"json": 50},
            "by_key": {KEYS.state: 50},
        }
        inbox.reject(M.LIMIT, KEYS.plan("surge"))
    finally:
        rep.close()
    last = node.events[-1]
    assert last["kind"] == "rejected" and last["level"] == "warning" and last["data"]["total"] == 51
    assert last["data"]["by_reason"] == {"json": 50, "limit": 1}
    rep.close()
    assert node.events[-1] is last  # no new counts: nothing more


def test_rejected_keys_are_bounded():
    inbox = Inbox()
    for i in range(500):
        inbox.reject(M.UNKNOWN_CONTROLLER, KEYS.plan(f"fuzz{i}"))
    r = inbox.rejections()
    assert (
        r["total"] == 500
        and len(r["by_key"]) == RejectionCounts.MAX_KEYS + 1
        and r["by_key"]["other"] == 500 - RejectionCounts.MAX_KEYS
    )


def test_summary_takes_the_last_counts_of_each_process():
    def ev(src, data, kind="rejected"):
        return {
            "seq": 0,
            "t": 0.0,
            "source": src,
            "level": "warning",
            "kind": kind,
            "text": "",
            "data": data,
        }

    events = [
        ev("plant", {"total": 2, "by_reason": {"json": 2}, "by_key": {"k/plan/a": 2}}),
        ev("surge", {"total": 1, "by_reason": {"limit": 1}, "by_key": {"k/state": 1}}),
        ev(
            "plant",
            {"total": 5, "by_reason": {"json": 4, "stale_seq": 1}, "by_key": {"k/plan/a": 5}},
        ),
        ev(
            "plant", {"steps": 9, "rejected_messages": {"json": 4, "stale_seq": 2}}, "finished"
        ),  # final, by reason
        ev(
            "surge", {"total": True, "by_reason": {"limit": "x"}}
        ),  # garbage: nothing counted from it
        ev("fake", {"by_reason": [1]}),
    ]
    r = rejected_messages(events)
    assert r["total"] == 7 and r["by_reason"] == {"json": 4, "limit": 1, "stale_seq": 2}
    assert r["by_process"]["plant"] == {
        "total": 6,
        "by_reason": {"json": 4, "stale_seq": 2},
        "by_key": {"k/plan/a": 5},
    }
    assert r["by_process"]["surge"]["total"] == 1
    s = summarise([("dmpc/rov0/event/plant", 0, 0, e) for e in events], "dmpc", "x.mcap")
    assert s[
        "rejected_messages"
    ] == r and "rejected msgs     7: json 4, limit 1, stale_seq 2" in format_table(s)
    assert "rejected msgs" not in format_table(summarise([], "dmpc", "x.mcap"))


# -- the recorder ----------------------------------------------------------------------------------
def test_recorder_keeps_invalid_payloads_cuts_oversized_ones_and_counts_them(tmp_path):
    out = tmp_path / "r.mcap"
    rec = Recorder(KEYS, McapRecorderWriter(str(out)), flush_interval_s=0.1)
    rec.start()
    big = b'{"seq": 1, "junk": "' + b"x" * (2 << 20) + b'"}'
    rec.enqueue(KEYS.state, STATE.encode(state(0)), time.time_ns())
    rec.enqueue(KEYS.state, b"{broken", time.time_ns())
    for _ in range(20):  # a flood of large messages: only their heads are queued
        rec.enqueue(KEYS.plan("surge"), big, time.time_ns())
    assert rec._queued_bytes < 10_000
    rec.enqueue(KEYS.path, big, time.time_ns())  # beyond even the path's cap
    rec.stop()
    rec.writer.finish()
    entries = read_recording(str(out)).entries
    truncated = [e for e in entries if e.topic == f"{KEYS.root}/recorder/truncated"]
    assert len(truncated) == 21 and all(
        e.data["size"] == len(big)
        and e.data["reason"] == "oversize"
        and len(e.raw) < 2 * RECORD_HEAD_BYTES
        for e in truncated
    )
    assert [e.raw for e in entries if e.topic == KEYS.state][1] == b"{broken"  # kept as it came
    counts = [e.data for e in entries if e.topic == KEYS.event("recorder")]
    assert counts[-1]["kind"] == "rejected" and counts[-1]["data"]["total"] == 22
    assert counts[-1]["data"]["by_reason"] == {"json": 1, "oversize": 21}
    assert counts[-1]["data"]["by_key"] == {KEYS.state: 1, KEYS.plan("surge"): 20, KEYS.path: 1}
    assert os.path.getsize(out) < 200_000  # 42 MB of garbage, not kept


def test_recorder_memory_is_bounded_when_the_disk_is_slower_than_the_bus(tmp_path, monkeypatch):
    import recorder.core as R

    monkeypatch.setattr(R, "MAX_QUEUED_BYTES", 100_000)
    rec = Recorder(
        KEYS, McapRecorderWriter(str(tmp_path / "r.mcap"))
    )  # no writer thread: nothing leaves the queue
    valid = PATH.encode(
        {
            **path(),
            "points": [[0.5, 0.25, 0.125]] * 200,
            "target_points": [[0.5, 0.25, 0.125]] * 200,
        }
    )
    assert len(valid) > RECORD_HEAD_BYTES
    for _ in range(200):
        rec.enqueue(KEYS.path, valid, time.time_ns())
    assert rec._queued_bytes <= 100_000 + len(valid)
    items = []
    while not rec._queue.empty():
        items.append(rec._queue.get())
    assert len(items) == 200 and any(
        len(i) == 4 for i in items
    )  # none dropped: the late ones as heads, marked
    rec.writer.finish()


def test_a_recording_with_deeply_nested_garbage_reads_back(tmp_path):
    from common.recording.mcap_io import read_messages

    out = tmp_path / "r.mcap"
    with McapRecorderWriter(str(out)) as w:
        w.write(KEYS.state, b"[" * 5000, 1, 1, "dmpc.state")
    assert read_messages(str(out), valid_only=True) == []


# -- bench.fuzz ------------------------------------------------------------------------------------
def test_fuzz_command_line():
    help_ = subprocess.run(
        [sys.executable, "-m", "bench.fuzz", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert help_.returncode == 0 and "--connect" in help_.stdout and "--seed" in help_.stdout
    for args, needle in (
        (["--duration", "5"], "--connect"),
        (["--connect", "tcp/127.0.0.1:1", "--rate", "x"], "--rate"),
        (["--connect", "nonsense"], "invalid Zenoh endpoint"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "bench.fuzz", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert (
            p.returncode == 2 and needle in p.stderr and len(p.stderr.strip().splitlines()) == 1
        ), p.stderr


def test_fuzz_garbage_is_invalid_for_every_decoder():
    from bench.fuzz import COPIES, Fuzzer

    fz = Fuzzer("rov0", seed=3, large_bytes=4096)
    for k in range(30):  # as if it had listened to a run
        fz.on_sample(Sample(KEYS.state, STATE.encode(state(k))))
    n = 0
    for _ in range(400):
        got = fz.draw(large=n % 20 == 0)
        if got is None:
            continue
        key, cat, payload = got
        n += 1
        if cat in COPIES:
            assert decode_on_key(key, payload)["seq"] <= 29
        else:
            with pytest.raises(MessageError):
                decode_on_key(key, payload)
    assert n > 300 and fz.gave_up < 5


# -- end to end ------------------------------------------------------------------------------------
def fuzz_the_run(run, *fuzz_args: str) -> None:
    """Driver of a fuzzed background run: once the plant has started (seen on a session of
    our own), bench.fuzz with ``fuzz_args`` through the run's --listen endpoint."""
    import zenoh

    from common.bus.transport import make_config

    run.data["t0"] = time.monotonic()
    started = []
    session = None
    deadline = time.monotonic() + 300
    while session is None and time.monotonic() < deadline and run.popen.poll() is None:
        try:
            session = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{run.port}"]))
        except Exception:  # the router is not up yet
            time.sleep(0.5)
    assert session is not None, "could not join the run"
    with session:
        sub = session.declare_subscriber(
            KEYS.event_any,
            lambda s: (
                started.append(1)
                if b'"kind":"started"' in s.payload.to_bytes()
                and b'"source":"plant"' in s.payload.to_bytes()
                else None
            ),
        )
        try:
            while not started and time.monotonic() < deadline and run.popen.poll() is None:
                time.sleep(0.1)
        finally:
            sub.undeclare()
    assert started, f"the run did not start: {run.popen.poll()}"
    fuzz_json = run.tmp / "fuzz.json"
    fuzz = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.fuzz",
            "--connect",
            f"tcp/127.0.0.1:{run.port}",
            *fuzz_args,
            "--json",
            str(fuzz_json),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _, f_err = fuzz.communicate(timeout=120)
    finally:
        if fuzz.poll() is None:
            fuzz.kill()
            fuzz.communicate()
    assert fuzz.returncode == 0, f_err[-3000:]
    run.data["fuzz_json"] = fuzz_json


scenario(
    "fuzzed",
    ["--clock", "realtime", "--duration", "20"],
    lambda run: fuzz_the_run(run, "--duration", "14", "--seed", "1"),
    users=("test_fuzzer_on_every_key_of_a_realtime_run",),
    exclusive=True,
)


@pytest.mark.realtime
def test_fuzzer_on_every_key_of_a_realtime_run(background):
    """launch.py --clock realtime --duration 20; 14 s of bench.fuzz through --listen."""
    from common.recording.mcap_io import read_run

    run = background["fuzzed"].result()
    out = run.out
    wall = time.monotonic() - run.data["t0"]
    assert run.left == [], run.left
    assert run.returncode == 0, run.stderr()[-4000:]
    fz = json.loads(run.data["fuzz_json"].read_text())
    s = load_summary(out)
    print(
        f"\nwall {wall:.1f} s; fuzzer sent {fz['total']} ({fz['by_category']}); "
        f"rejected {s['rejected_messages']['total']} {s['rejected_messages']['by_reason']}; "
        f"RMS {s['rms_position_error_m'] * 100:.2f} cm; {s['deadline_misses']} deadline misses; "
        f"step latency p50 {s['step_latency_ms']['p50']:.1f} ms"
    )
    print(json.dumps({src: p["total"] for src, p in s["rejected_messages"]["by_process"].items()}))

    # no process crashed: no error, none restarted, the plant finished; on the path from
    # 5 s on as without the fuzzer, and no plan late
    assert s["completed"] and s["errors"] == [] and s["restarts"] == []
    t, e = path_errors(out)
    print(f"max error from 5 s {e[t >= 5].max() * 100:.3f} cm")
    assert e[t >= 5].max() <= ONCE_ON_PATH_MAX_M
    assert s["deadline_misses"] == 0, missed_deadlines(out)
    assert fz["total"] > 500 and fz["gave_up"] == 0

    # every thrust the plant applied is finite and within the limits (the fuzzer's own are
    # told apart by their digests: it sends no copy of a thrust)
    rec = read_run(out)
    fuzz_digests = set(fz["digests"].get(KEYS.thrust, []))
    mine = [
        e
        for e in rec.entries
        if e.topic == KEYS.thrust and hashlib.sha256(e.raw).hexdigest() not in fuzz_digests
    ]
    theirs = [
        e
        for e in rec.entries
        if e.topic == KEYS.thrust and hashlib.sha256(e.raw).hexdigest() in fuzz_digests
    ]
    cut = [
        e
        for e in rec.entries
        if e.topic == f"{KEYS.root}/recorder/truncated" and e.data["key"] == KEYS.thrust
    ]  # its large ones
    assert len(theirs) + len(cut) == fz["invalid_by_key"].get(KEYS.thrust, 0) > 0
    assert [THRUST.decode(e.raw)["seq"] for e in mine] == list(range(200))
    for e in mine:
        th = e.data
        assert np.all(np.isfinite(th["thrusts"])) and np.all(
            np.abs(th["thrusts"]) <= np.asarray(P.geometry.thrust_max) + 1e-9
        )
        assert np.all(np.abs(th["u_cmd"]) <= np.asarray(P.tau_max) + 1e-9)

    # every rejection counted. Exact: every garbage message (invalid for decode_on_key; the
    # fuzzer checks each before it sends it) is counted once by every process that receives
    # it, under a content reason, and legitimate messages never are. So: the recorder (all
    # keys) counts exactly the fuzzer's garbage per key; the plant (plan/*) and each agent
    # (state, reference, round/*, event) count exactly the garbage on their keys under content
    # reasons; an agent counts every message on state and reference exactly, copies
    # included (a replay or duplicate of a state or reference is always stale or a
    # duplicate, and realtime states are never re-sent), and counts the copies of its own
    # plans as from a controller that is not its peer. Not exact (>=): the other copies of
    # plans, since a legitimate plan that comes more than a step late is stale too.
    rej = s["rejected_messages"]
    procs = rej["by_process"]
    assert rej["total"] > 0 and set(procs) >= {
        "plant",
        "recorder",
        "surge",
        "heave",
        "roll",
        "pitch",
        "yaw",
    }
    invalid, copies = fz["invalid_by_key"], fz["copies_by_key"]
    assert {k: n for k, n in procs["recorder"]["by_key"].items()} == {
        k: n for k, n in invalid.items() if n
    }
    context = {M.STALE_SEQ, M.FUTURE_SEQ, M.DUPLICATE}
    content = lambda p: sum(n for r, n in p["by_reason"].items() if r not in context)  # noqa: E731
    plan_keys = [k for k in invalid if k.startswith(KEYS.root + "/plan/")]
    round_keys = [k for k in invalid if k.startswith(KEYS.root + "/round/")]
    # the plant reads final plans, the planner's windows and its events (target_pending)
    plant_keys = plan_keys + [k for k in (KEYS.event("fuzz"), KEYS.target) if k in invalid]
    assert content(procs["plant"]) == sum(invalid[k] for k in plant_keys)
    assert procs["plant"]["total"] - content(procs["plant"]) >= sum(
        copies.get(k, 0) for k in plan_keys
    )
    for name in ("surge", "heave", "roll", "pitch", "yaw"):
        p = procs[name]
        # (an agent reads the exchange rounds' plans, not the final ones) ... and the
        # copies of its own plans: from someone else under its name (not a peer)
        assert content(p) == sum(
            invalid[k]
            for k in round_keys + [KEYS.state, KEYS.reference, KEYS.event("fuzz")]
            if k in invalid
        ) + copies.get(KEYS.round(name), 0), name
        for k in (KEYS.state, KEYS.reference):
            assert p["by_key"].get(k, 0) == invalid.get(k, 0) + copies.get(k, 0), (name, k)
        assert p["total"] >= sum(
            invalid.get(k, 0) + copies.get(k, 0)
            for k in round_keys + [KEYS.state, KEYS.reference, KEYS.event("fuzz")]
        )


#: the flood: heavy messages only (200 KB of valid JSON each, under the types' 256 KiB
#: cap, which a receiver would have to parse whole to reject) at 120 a second, 24 MB/s;
#: the same flood bench.load measures
FLOOD = tuple(load_bench.FLOOD)
scenario(
    "flooded",
    ["--clock", "realtime", "--duration", "20"],
    lambda run: fuzz_the_run(run, *FLOOD),
    users=("test_a_flood_costs_the_flooder_not_the_controllers",),
    exclusive=True,
)


@pytest.mark.realtime
def test_a_flood_costs_the_flooder_not_the_controllers(background):
    """12 s of heavy messages from one publisher in a 20 s realtime run. Every control
    process (the agents, the plant, launch.py) rejects each one by its size before parsing
    it (caps by key: 8 KiB for a state, horizon_max_bytes for plans and references); the
    recorder, which keeps what it can, parses no more of them than the publisher's byte
    budget and keeps the head of the rest. Each is counted exactly once by every receiver,
    and none of the run's own is; the loop keeps its deadlines and its tracking."""
    from common.bus.admission import BYTES_PER_S

    run = background["flooded"].result()
    assert run.left == [], run.left
    assert run.returncode == 0, run.stderr()[-4000:]
    fz = json.loads(run.data["fuzz_json"].read_text())
    s = load_summary(run.out)
    rej = s["rejected_messages"]["by_process"]
    print(
        f"\nflood of {fz['total']} heavy messages; "
        f"RMS {s['rms_position_error_m'] * 100:.2f} cm; {s['deadline_misses']} deadline misses; "
        f"step latency p50 {s['step_latency_ms']['p50']:.1f} ms "
        f"p99 {s['step_latency_ms']['p99']:.1f} ms"
    )
    print(json.dumps({src: p["by_reason"] for src, p in rej.items()}))
    assert s["completed"] and s["errors"] == [] and s["restarts"] == []
    sent = fz["invalid_by_key"]
    assert fz["total"] == fz["by_category"]["heavy"] == sum(sent.values()) > 1000
    plan_sent = sum(n for k, n in sent.items() if "/plan/" in k)
    # what each process receives of the flood, counted exactly once (and nothing else is)
    expect = {"recorder": fz["total"], "plant": plan_sent, "launch": sent.get(KEYS.state, 0)}
    # (an agent reads state, reference and the rounds' plans: all but the final plans)
    expect.update({c: fz["total"] - plan_sent for c in ("surge", "heave", "roll", "pitch", "yaw")})
    context = (M.STALE_SEQ, M.FUTURE_SEQ, M.DUPLICATE)
    for proc, n in expect.items():
        p = rej[proc]
        # the flood fails a size or shape check before any seq rule, so it is counted under
        # a content reason or as rate_limited, once; the run's own messages only ever under
        # a context reason (a plan that came more than a step late is stale)
        assert p["total"] - sum(p["by_reason"].get(r, 0) for r in context) == n, (proc, p)
        if proc != "recorder":  # none parsed
            assert p["by_reason"].get(M.OVERSIZE, 0) == n, (proc, p)
    # the recorder: states cut to their head by size, plans and references parsed up to the
    # budget (one second's burst and the flood's 12 s, +1 s slack), the rest cut to their head
    r = rej["recorder"]["by_reason"]
    assert r.get(M.OVERSIZE, 0) == sent.get(KEYS.state, 0)
    parsed = fz["total"] - r.get(M.OVERSIZE, 0) - r.get(M.RATE_LIMITED, 0)
    assert r.get(M.RATE_LIMITED, 0) > 0 and parsed * 200_000 <= BYTES_PER_S * (1 + 13), r
    # the loop keeps its deadlines and its tracking
    t, e = path_errors(run.out)
    print(f"max error from 5 s {e[t >= 5].max() * 100:.3f} cm")
    assert s["deadline_misses"] == 0, missed_deadlines(run.out)
    assert e[t >= 5].max() <= ONCE_ON_PATH_MAX_M
