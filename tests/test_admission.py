"""Admission before decoding: per-publisher budgets (common.bus.admission), checks by key, and
what the control processes' callbacks and the recorder do with a flood. In process; the
flood across real processes is in test_hostile.py."""

from __future__ import annotations

import orjson

from common.bus import messages as M
from common.bus.admission import (
    BYTES_PER_S,
    MAX_PUBLISHERS,
    MSGS_PER_S,
    UNSTAMPED,
    Gate,
    publisher_of,
)
from common.bus.keys import Keys
from common.bus.transport import Inbox
from common.model.params import DT, RobotParams

KEYS = Keys("rov0")
N = 6
P = RobotParams()


class Stamp:
    def __init__(self, zid: str):
        self.zid = zid

    def get_id(self):
        return self.zid


class Sample:
    """A Zenoh sample as a callback sees it: key, payload, the publisher's timestamp."""

    def __init__(self, key: str, payload: bytes, zid: str | None = "aa"):
        self.key_expr = key
        self.payload = Payload(payload)
        self.timestamp = Stamp(zid) if zid else None


class Payload(bytes):
    def to_bytes(self) -> bytes:
        return bytes(self)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def counter():
    inbox = Inbox()
    return inbox, inbox.reject


def test_a_publisher_gets_its_budget_and_no_more_and_the_others_keep_theirs():
    inbox, count = counter()
    clock = Clock()
    gate = Gate(count, msgs_per_s=100, bytes_per_s=1e9, clock=clock)
    flood = [gate.admit(Sample(KEYS.state, b"x", "bad")) for _ in range(1000)]
    assert sum(flood) == 100  # one second's burst
    assert all(gate.admit(Sample(KEYS.state, b"x", "plant")) for _ in range(100))  # untouched
    clock.t = 0.5  # half a second later: half a budget more
    assert sum(gate.admit(Sample(KEYS.state, b"x", "bad")) for _ in range(1000)) == 50
    r = inbox.rejections()
    assert r["by_reason"] == {M.RATE_LIMITED: 900 + 950} and r["by_key"] == {KEYS.state: 1850}
    assert gate.dropped == 1850


def test_the_byte_budget_counts_payload_sizes():
    inbox, count = counter()
    clock = Clock()
    gate = Gate(count, msgs_per_s=1e9, bytes_per_s=100_000, clock=clock)
    big = b"0" * 19_000
    assert [gate.admit(Sample(KEYS.plan("surge"), big)) for _ in range(7)] == [True] * 5 + [
        False
    ] * 2
    assert gate.admit(Sample(KEYS.plan("surge"), b"{}"))  # a small one still fits
    clock.t = 1.0
    assert gate.admit(Sample(KEYS.plan("surge"), big))


def test_unstamped_publishers_share_a_budget_and_the_table_is_bounded():
    inbox, count = counter()
    gate = Gate(count, msgs_per_s=10, bytes_per_s=1e9, clock=Clock())
    assert publisher_of(Sample(KEYS.state, b"", None)) == UNSTAMPED
    assert sum(gate.admit(Sample(KEYS.state, b"", None)) for _ in range(30)) == 10
    # a flood from ever new ids: beyond MAX_PUBLISHERS they share one bucket
    admitted = sum(
        gate.admit(Sample(KEYS.state, b"", f"id{i}")) for i in range(MAX_PUBLISHERS + 500)
    )
    assert len(gate._buckets) <= MAX_PUBLISHERS + 1
    assert admitted <= MAX_PUBLISHERS + 10


def test_the_budgets_are_far_above_what_a_legitimate_publisher_sends():
    """The busiest legitimate publisher to one process: the plant in a lockstep run at ~175
    steps a second (state, reference, thrust at horizon 6), or a controller's plans at
    horizon 100; each must be under a tenth of the byte budget and a third of the messages'."""
    from common.bus.messages import PLAN, REFERENCE, STATE, THRUST

    st = {
        "seq": 5,
        "t": 5 * DT,
        "eta": [0.1] * 6,
        "nu": [0.1] * 6,
        "eta_ref": [0.1] * 6,
        "nu_ref": [0.1] * 6,
        "final": False,
    }
    ref = {
        "seq": 5,
        "t": 5 * DT,
        "target": "feasible",
        "x_ref": [[0.123456789] * 12] * (N + 1),
        "u_ref": [[0.123456789] * 5] * N,
    }
    th = {
        "seq": 5,
        "t": 5 * DT,
        "u_cmd": [0.1] * 5,
        "thrusts": [0.1] * 5,
        "tau": [0.1] * 6,
        "disturbance": [0.0] * 6,
        "saturated": False,
        "state_stamp_ns": 1,
        "plans_in_ns": 2,
        "deadline_miss": {},
    }
    per_step = sum(len(t.encode(m)) for t, m in ((STATE, st), (REFERENCE, ref), (THRUST, th)))
    assert 175 * per_step < BYTES_PER_S / 10 and 3 * 175 < MSGS_PER_S / 3
    plan100 = {
        "seq": 5,
        "t": 5 * DT,
        "controller": "surge",
        "round": 2,
        "final": True,
        "u": [0.123456789] * 100,
        "x_pred": [[0.123456789] * 12] * 101,
        "solve_ms": 1.0,
        "status": "ok",
        "iterations": 2,
        "peer_seq": {},
        "stale": False,
    }
    assert 30 * len(PLAN.encode(plan100)) < BYTES_PER_S / 10  # 3 rounds, 10 steps a second


def test_an_agent_drops_a_flood_undecoded_and_keeps_every_state_of_the_plant():
    from agents.io import AgentIO

    inbox = Inbox()
    io_ = AgentIO("heave", inbox, N)
    io_.intake.gate = Gate(
        inbox.reject,
        msgs_per_s=1e9,
        bytes_per_s=100_000,
        clock=Clock(),
        max_bytes=io_.intake.gate.max_bytes,
    )
    heavy = orjson.dumps(
        {"seq": 1, "t": 0.1, "stamp_ns": 1, "eta": [0.5] * 1700}
    )  # ~7 KB: under the cap
    for _ in range(50):
        io_.on_state(Sample(KEYS.state, heavy, "flooder"))
    for k in range(20):
        st = {
            "seq": k,
            "t": k * DT,
            "stamp_ns": 1,
            "eta": [0.1] * 6,
            "nu": [0.0] * 6,
            "eta_ref": [0.1] * 6,
            "nu_ref": [0.0] * 6,
            "final": False,
        }
        io_.on_state(Sample(KEYS.state, M.STATE.encode(st), "plant"))
    r = inbox.rejections()
    assert r["total"] == 50 and r["by_reason"][M.RATE_LIMITED] == 50 - r["by_reason"][M.SHAPE]
    assert len(heavy) < M.MAX_FIXED_PAYLOAD_BYTES and r["by_reason"][M.SHAPE] == 100_000 // len(
        heavy
    )  # what its budget let through
    assert sorted(inbox.seqs("state")) == list(range(20))  # none of the plant's lost


def test_a_plan_on_the_key_of_no_peer_is_rejected_before_it_is_decoded():
    from agents.io import AgentIO
    from plant.book import PlanBook

    inbox = Inbox()
    io_ = AgentIO("heave", inbox, N)
    book = PlanBook(Inbox(), ["surge", "heave"], N, P.tau_max)
    for key in (
        KEYS.plan("heave"),
        KEYS.plan("cmpc"),
        KEYS.plan("fuzz"),
    ):  # own, not in the run, none
        io_.on_plan(Sample(key, b"not even json"))
    for key in (KEYS.plan("yaw"), KEYS.plan("fuzz")):
        book.on_plan(Sample(key, b"not even json"))
    assert inbox.rejections()["by_reason"] == {M.UNKNOWN_CONTROLLER: 3}
    assert book.inbox.rejections()["by_reason"] == {M.UNKNOWN_CONTROLLER: 2}
    assert M.decode_on_key.__doc__ and "before the payload is touched" in M.decode_on_key.__doc__


def test_the_recorder_keeps_the_head_of_what_a_flood_brings_past_its_budget(tmp_path):
    from common.recording.mcap_io import McapRecorderWriter, read_recording
    from recorder.core import RECORD_HEAD_BYTES, Recorder

    path = tmp_path / "r.mcap"
    writer = McapRecorderWriter(str(path))
    rec = Recorder(KEYS, writer)
    rec.gate = Gate(rec.gate.count, msgs_per_s=10, bytes_per_s=1e9, clock=Clock())
    payload = b'{"garbage": "' + b"x" * 5000 + b'"}'
    for _ in range(25):
        rec.on_sample(Sample(KEYS.state, payload, "flooder"))
    rec.start()
    rec.stop()
    writer.finish()
    entries = read_recording(str(path)).entries
    cut = [e for e in entries if e.topic == f"{KEYS.root}/recorder/truncated"]
    whole = [e for e in entries if e.topic == KEYS.state]
    assert len(whole) == 10 and len(cut) == 15
    assert all(
        e.data["reason"] == M.RATE_LIMITED
        and e.data["size"] == len(payload)
        and len(e.data["head"]) <= RECORD_HEAD_BYTES
        for e in cut
    )
    assert rec.rejected["by_reason"] == {M.SCHEMA: 10, M.RATE_LIMITED: 15} and rec.rejected[
        "by_key"
    ] == {KEYS.state: 25}


def test_a_payload_over_its_keys_cap_is_oversize_before_it_costs_any_budget():
    """Caps by key, before the budget: state and thrust 8 KiB, plans and references by the
    run's horizon (horizon_max_bytes), the rest their type's."""
    from common.bus.admission import receiver_max_bytes

    cap = receiver_max_bytes(N)
    assert cap(KEYS.state) == cap(KEYS.thrust) == M.MAX_FIXED_PAYLOAD_BYTES
    assert cap(KEYS.plan("surge")) == cap(KEYS.reference) == M.horizon_max_bytes(N) < 16 * 1024
    assert (
        cap(KEYS.event("plant")) == M.MAX_EVENT_PAYLOAD_BYTES
        and cap(KEYS.path) == M.MAX_PATH_PAYLOAD_BYTES
    )
    assert M.horizon_max_bytes(100) < M.MAX_PAYLOAD_BYTES
    inbox, count = counter()
    gate = Gate(count, msgs_per_s=1e9, bytes_per_s=100_000, clock=Clock(), max_bytes=cap)
    big_plan = b"0" * (M.horizon_max_bytes(N) + 1)
    assert not any(gate.admit(Sample(KEYS.plan("surge"), big_plan)) for _ in range(100))
    assert all(
        gate.admit(Sample(KEYS.plan("surge"), b"0" * 10_000)) for _ in range(10)
    )  # the budget is untouched
    assert inbox.rejections()["by_reason"] == {M.OVERSIZE: 100}


def test_the_largest_legitimate_messages_fit_their_caps():
    """A plan and a reference at N = 100 (the largest horizon), the centralised plan, a
    state, a thrust and an event with the longest text and a full rejection count."""
    from common.bus.messages import EVENT, PLAN, REFERENCE, STATE, THRUST

    n = 100
    x = [[-0.123456789012345] * 12] * (n + 1)
    plan = {
        "seq": 10**6,
        "t": 10**6 * DT,
        "controller": "cmpc",
        "round": 49,
        "final": True,
        "u": [[-0.123456789012345] * 5] * n,
        "x_pred": x,
        "solve_ms": 123.456789,
        "status": "fallback(max_iter)",
        "iterations": 100,
        "peer_seq": {c: 10**6 for c in ("surge", "heave", "roll", "pitch", "yaw")},
        "stale": True,
        "state_recv_ns": 2**62,
        "ready_ns": 2**62,
    }
    ref = {
        "seq": 10**6,
        "t": 10**6 * DT,
        "target": "feasible",
        "x_ref": x,
        "u_ref": [[-0.123456789012345] * 5] * n,
    }
    assert (
        3 * len(PLAN.encode(plan)) < M.horizon_max_bytes(n) * 1.5
        and len(REFERENCE.encode(ref)) < M.horizon_max_bytes(n) / 2
    )
    st = {
        "seq": 10**6,
        "t": 10**6 * DT,
        "eta": [-1234.56789012345] * 3 + [-1.23456789012345] * 3,
        "nu": [-12.3456789012345] * 6,
        "eta_ref": [-1234.56789012345] * 3 + [-1.23456789012345] * 3,
        "nu_ref": [-12.3456789012345] * 6,
        "final": False,
        "resent": True,
    }
    th = {
        "seq": 10**6,
        "t": 10**6 * DT,
        "u_cmd": [-1.23456789012345] * 5,
        "thrusts": [-1.23456789012345] * 5,
        "tau": [-1.23456789012345] * 6,
        "disturbance": [-1.23456789012345] * 6,
        "saturated": True,
        "state_stamp_ns": 2**62,
        "plans_in_ns": 2**62,
        "deadline_miss": {c: 1 for c in ("surge", "heave", "roll", "pitch", "yaw")},
        "plan_recv_ns": {c: 2**62 for c in ("surge", "heave", "roll", "pitch", "yaw")},
        "fallback": {c: 1 for c in ("surge", "heave", "roll", "pitch", "yaw")},
    }
    assert (
        4 * len(STATE.encode(st)) < M.MAX_FIXED_PAYLOAD_BYTES
        and 4 * len(THRUST.encode(th)) < M.MAX_FIXED_PAYLOAD_BYTES
    )
    counts = {
        "total": 10**6,
        "by_reason": {r: 10**5 for r in M.REASONS},
        "by_key": {f"dmpc/rov0/plan/{'x' * 40}{i}": 10**5 for i in range(65)},
    }
    ev = {
        "seq": 10**6,
        "t": 10**6 * DT,
        "source": "recorder",
        "level": "warning",
        "kind": "rejected",
        "text": "x" * 4096,
        "data": counts,
    }
    assert 2 * len(EVENT.encode(ev)) < M.MAX_EVENT_PAYLOAD_BYTES
