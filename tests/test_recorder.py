"""The recorder as a real process over real Zenoh on loopback (a router session in the test,
the recorder as a client): every message kept with its schema and times, the Foxglove topics
derived, a finished file on the plant's finished event, on SIGTERM and SIGINT, and the
flushed part recovered after SIGKILL."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import zenoh
from helpers_recorder import (
    ROOT,
    WAIT_S,
    event_payload,
    path_payload,
    plan_payload,
    recording_session,
    state_payload,
    thrust_payload,
    wait_until,
)

from common.bus.keys import Keys
from common.bus.messages import TYPES
from common.recording.foxglove import METRICS, FoxgloveTopics, metrics_schema
from common.recording.mcap_io import read_recording

KEYS = Keys("rov0")


def from_bus(e) -> bool:
    """An entry that came from the bus: not a Foxglove topic derived by the recorder, nor its
    own count of the invalid payloads it kept (an event of source recorder), nor its own
    heartbeat."""
    return (
        "/foxglove/" not in e.topic
        and "/heartbeat/" not in e.topic
        and not (isinstance(e.data, dict) and e.data.get("source") == "recorder")
    )


BLOCK = zenoh.CongestionControl.BLOCK  # the test must not drop its own messages
MALFORMED_STATE = b'{"seq": 3, "eta": "not a vector", "stamp_ns": 42}'
NOT_JSON = b"\xff\xfe garbage"


def publish_run(session, steps: int = 12) -> list:
    """Publish a small run (path, states, plans, thrusts, a malformed state, a payload on an
    untyped key that is not JSON); returns [(key, payload, time before put, time after)]."""
    sent = []

    def put(key, payload):
        before = time.time_ns()
        session.put(key, payload, congestion_control=BLOCK)
        sent.append((key, payload, before, time.time_ns()))

    put(KEYS.event("plant"), event_payload("started"))
    put(KEYS.path, path_payload())
    for k in range(steps):
        put(KEYS.state, state_payload(k))
        put(KEYS.plan("surge"), plan_payload(k, "surge"))
        put(KEYS.plan("yaw"), plan_payload(k, "yaw"))
        put(KEYS.thrust, thrust_payload(k))
    put(KEYS.state, MALFORMED_STATE)
    put(f"{KEYS.root}/debug/blob", NOT_JSON)
    return sent


def finish_and_wait(session, proc) -> tuple[int, str]:
    session.put(KEYS.event("plant"), event_payload("finished"), congestion_control=BLOCK)
    try:
        _, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired as exc:
        proc.kill()
        _, err = proc.communicate(timeout=WAIT_S)
        raise AssertionError(
            f"recorder did not exit within {WAIT_S} s of the finished event: {err[-2000:]}"
        ) from exc
    return proc.returncode, err


def test_records_every_message_with_schemas_and_times(tmp_path):
    with recording_session(tmp_path) as (session, proc, out):
        sent = publish_run(session)
        code, err = finish_and_wait(session, proc)
    assert code == 0, err
    lines = err.strip().splitlines()
    assert (
        len(lines) == 2
        and lines[0].startswith("[recorder] recording dmpc/rov0/**")
        and "finished" in lines[1]
    )
    assert "Traceback" not in err

    rec = read_recording(str(out))
    assert rec.finished
    bus = [e for e in rec.entries if from_bus(e)]
    # every message, in publish order (one publisher, one route: FIFO), bytes unchanged
    assert [(e.topic, e.raw) for e in bus[:-1]] == [(k, p) for k, p, _, _ in sent]
    assert bus[-1].data["kind"] == "finished"
    sim = 0  # log_time: the newest simulated time of a valid state so far (ns)
    for e, (key, payload, before, _after) in zip(bus, sent, strict=False):
        assert before <= e.publish_time <= time.time_ns()  # publish_time: the receive time
        if key == KEYS.state and payload != MALFORMED_STATE:
            sim = max(sim, round(e.data["t"] * 1e9))
        assert e.log_time == sim, (key, e.log_time, sim)
    # schemas: one per type, the type's JSON Schema; untyped key on schema id 0
    by_topic = rec.schema_of_topic()
    assert by_topic[KEYS.state] == "dmpc.state" and by_topic[KEYS.plan("yaw")] == "dmpc.plan"
    assert (
        by_topic[KEYS.thrust] == "dmpc.thrust"
        and by_topic[KEYS.event("plant")] == "dmpc.event"
        and by_topic[KEYS.path] == "dmpc.path"
    )
    assert by_topic[f"{KEYS.root}/debug/blob"] is None
    for name, encoding, data in rec.schemas.values():
        assert encoding == "jsonschema"
        if name == METRICS:  # derived, like the foxglove.* ones
            assert json.loads(data) == metrics_schema()
        elif name.startswith("dmpc."):
            assert json.loads(data) == TYPES[name[5:]].schema()
    # the malformed state is kept on the state channel
    malformed = [e for e in rec.entries if e.raw == MALFORMED_STATE]
    assert len(malformed) == 1 and malformed[0].schema_name == "dmpc.state"
    # Foxglove topics derived from the valid states and the path
    fox = FoxgloveTopics(KEYS.root)
    groups = rec.by_topic()
    assert len(groups[fox.pose]) == 12 and len(groups[fox.tf]) == 13  # + the static world->ned
    assert (
        len(groups[fox.reference_path]) == 1
        and len(groups[fox.target_path]) == 1
        and len(groups[fox.scene]) == 1
    )
    assert [len(e.data["poses"]) for e in groups[fox.path]] == [
        1,
        11,
        12,
    ]  # states 0, 10 and the end
    state_by_time = {e.log_time: e for e in groups[KEYS.state] if e.raw != MALFORMED_STATE}
    for e in groups[fox.pose]:  # at its state's simulated time, stamped with it
        src = state_by_time[e.log_time]
        stamp = e.data["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == round(src.data["t"] * 1e9)
        assert e.publish_time == src.publish_time
        assert e.data["pose"]["position"]["x"] == src.data["eta"][0]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_mid_run_finishes_the_file(tmp_path, sig):
    with recording_session(tmp_path) as (session, proc, out):
        sent = publish_run(session, steps=5)
        # bounded wait: the recorder flushes at least every 0.5 s, so the messages show up
        # in the unfinished file; then stop it mid-run (no finished event)
        assert wait_until(
            lambda: len([e for e in read_recording(str(out)).entries if from_bus(e)]) == len(sent)
        )
        assert not read_recording(str(out)).finished
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=WAIT_S)
        assert proc.returncode == 0, err
    assert f"on {sig.name}" in err and "Traceback" not in err
    rec = read_recording(str(out))
    assert rec.finished  # read by the indexed reader
    assert [(e.topic, e.raw) for e in rec.entries if from_bus(e)] == [(k, p) for k, p, _, _ in sent]


def test_killed_recorder_leaves_the_flushed_messages(tmp_path):
    with recording_session(tmp_path) as (session, proc, out):
        sent = publish_run(session, steps=5)
        assert wait_until(
            lambda: len([e for e in read_recording(str(out)).entries if from_bus(e)]) == len(sent)
        )
        proc.kill()
        proc.wait(WAIT_S)
    rec = read_recording(str(out))
    assert not rec.finished
    assert [(e.topic, e.raw) for e in rec.entries if from_bus(e)] == [(k, p) for k, p, _, _ in sent]


def test_finished_event_from_another_source_does_not_stop_it(tmp_path):
    with recording_session(tmp_path) as (session, proc, out):
        session.put(
            KEYS.event("surge"), event_payload("finished", source="surge"), congestion_control=BLOCK
        )
        session.put(
            KEYS.event("plant"), event_payload("ready", source="plant"), congestion_control=BLOCK
        )
        code, err = finish_and_wait(session, proc)
    assert code == 0, err
    entries = read_recording(str(out)).entries
    kinds = [(e.data["source"], e.data["kind"]) for e in entries if "/event/" in e.topic]
    # its own ready event first (with what it subscribes to), then the bus's in order
    assert kinds == [
        ("recorder", "ready"),
        ("surge", "finished"),
        ("plant", "ready"),
        ("plant", "finished"),
    ]


def test_a_process_still_running_after_the_finished_event_is_recorded_until_it_leaves(tmp_path):
    """The estimator's final state follows the plant's end on another key; on a loaded
    machine by more than a second. The recorder records until the others have left. (The
    estimator's token is there before the recorder starts, as in a run: declared just
    before the plant's end, it reached a loaded recorder after the end, which then left.)"""
    tokens = []

    def estimator_alive(session):
        tokens.append(session.liveliness().declare_token(KEYS.alive("estimator")))

    with recording_session(tmp_path, before=estimator_alive) as (session, proc, out):
        token = tokens[0]
        session.put(KEYS.event("plant"), event_payload("finished"), congestion_control=BLOCK)
        time.sleep(2.5)  # well past the moment the recorder lingers once all have left
        late = state_payload(30)
        session.put(KEYS.state, late, congestion_control=BLOCK)
        token.undeclare()
        _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, err
    raws = [e.raw for e in read_recording(str(out)).entries]
    assert late in raws


@pytest.mark.parametrize(
    "args,message",
    [
        (["recorder", "--out", "x.mcap", "--robot", "bad/name"], "invalid robot name"),
        (["recorder", "--out", "/nonexistent-dir/x.mcap"], "does not exist"),
        (["recorder", "--out", "x.mcap", "--connect", "nonsense"], "invalid Zenoh endpoint"),
        (["recorder", "--out", "x.mcap", "--flush-interval", "5"], "--flush-interval"),
        (["plant", "--out", "x.mcap"], "invalid choice"),
        (["recorder"], "--out"),
    ],
)
def test_bad_command_line_is_one_line_and_exit_2(tmp_path, args, message):
    proc = subprocess.run(
        [sys.executable, "-m", "recorder", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_restarted_recorder_ends_when_the_plant_has_gone(monkeypatch):
    """A recorder restarted after the plant's finished event never hears it: it ends once
    no plant token has been seen for PLANT_GONE_S. A first attempt waits for the plant to
    come first (it starts before the plant)."""
    import recorder.process as rp

    class Node:
        roles: set = set()

        def alive(self):
            return set(self.roles)

    clock = [100.0]
    monkeypatch.setattr(rp.time, "monotonic", lambda: clock[0])
    first, restarted = rp.PlantWatch(Node(), restarted=False), rp.PlantWatch(Node(), True)
    clock[0] += 10 * rp.PLANT_GONE_S
    assert not first() and restarted() is False  # the restarted one starts counting
    clock[0] += rp.PLANT_GONE_S
    assert not first() and restarted() and restarted.gone
    node = Node()
    node.roles = {"plant"}
    watch = rp.PlantWatch(node, restarted=False)
    assert not watch()  # the plant runs
    node.roles = set()
    assert not watch()
    clock[0] += rp.PLANT_GONE_S / 2
    assert not watch()  # not yet
    clock[0] += rp.PLANT_GONE_S / 2
    assert watch()
