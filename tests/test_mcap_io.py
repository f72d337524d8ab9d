"""MCAP writing and reading: schemas, channels, times, invalid payloads, recovery of a file
whose writer died (cut short, or a real process killed with SIGKILL)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap

import pytest
from helpers_recorder import ROOT, WAIT_S, event_payload, plan_payload, state_payload

from common.bus.messages import STATE, TYPES
from common.recording.mcap_io import McapRecorderWriter, read_messages, read_recording, schema_data

STATE_KEY, PLAN_KEY, EVENT_KEY = "dmpc/rov0/state", "dmpc/rov0/plan/surge", "dmpc/rov0/event/plant"
T0 = 1_700_000_000_000_000_000  # ns since the Unix epoch


def write_sample_file(path, flush_after=None):
    """States, plans, one event, a non-JSON state and an untyped key; returns what was written
    as (topic, log_time, publish_time, payload)."""
    written = []
    w = McapRecorderWriter(str(path), metadata={"robot": "rov0"})
    for k in range(6):
        for topic, payload, schema in (
            (STATE_KEY, state_payload(k), "dmpc.state"),
            (PLAN_KEY, plan_payload(k), "dmpc.plan"),
        ):
            log_ns, pub_ns = T0 + 1000 * len(written), T0 + 1000 * len(written) - 250
            w.write(topic, payload, log_ns, pub_ns, schema)
            written.append((topic, log_ns, pub_ns, payload))
        if flush_after is not None and k == flush_after:
            w.flush()
    for topic, payload, schema in (
        (STATE_KEY, b"\x00not json", "dmpc.state"),
        ("dmpc/rov0/debug", b'{"x": 1}', None),
        (EVENT_KEY, event_payload("finished"), "dmpc.event"),
    ):
        log_ns = T0 + 1000 * len(written)
        w.write(topic, payload, log_ns, log_ns, schema)
        written.append((topic, log_ns, log_ns, payload))
    return w, written


def test_write_and_read_back(tmp_path):
    path = tmp_path / "a.mcap"
    w, written = write_sample_file(path)
    w.finish()
    w.finish()  # idempotent
    rec = read_recording(str(path))
    assert rec.finished
    assert [(e.topic, e.log_time, e.publish_time, e.raw) for e in rec.entries] == written
    # one schema per type used, JSON Schema of the message type, encoding jsonschema
    names = {name: (enc, data) for name, enc, data in rec.schemas.values()}
    assert set(names) == {"dmpc.state", "dmpc.plan", "dmpc.event"}
    for name, (enc, data) in names.items():
        assert enc == "jsonschema"
        assert json.loads(data) == TYPES[name.split(".")[1]].schema()
    # one channel per topic, JSON; the untyped key has schema id 0
    assert sorted(topic for topic, _, _ in rec.channels.values()) == sorted({w[0] for w in written})
    assert all(enc == "json" for _, enc, _ in rec.channels.values())
    assert rec.schema_of_topic()["dmpc/rov0/debug"] is None
    assert rec.schema_of_topic()[STATE_KEY] == "dmpc.state"
    assert rec.metadata["dmpc.run"] == {"robot": "rov0"}
    # decoded views; the non-JSON payload is kept with data None
    msgs = read_messages(str(path))
    assert msgs[0].data == STATE.decode(written[0][3])
    topic, log_ns, pub_ns, data = msgs[0]
    assert (topic, log_ns, pub_ns) == written[0][:3]
    bad = [e for e in rec.entries if e.raw == b"\x00not json"]
    assert len(bad) == 1 and bad[0].data is None and bad[0].schema_name == "dmpc.state"
    assert len(read_messages(str(path), valid_only=True)) == len(written) - 1
    assert [len(v) for k, v in sorted(rec.by_topic().items())] == [1, 1, 6, 7]


def test_write_after_finish_is_an_error(tmp_path):
    w = McapRecorderWriter(str(tmp_path / "b.mcap"))
    w.finish()
    with pytest.raises(ValueError):
        w.write(STATE_KEY, state_payload(0), T0, T0, "dmpc.state")
    with pytest.raises(ValueError):
        w.flush()


def test_out_of_range_times_fall_back(tmp_path):
    path = tmp_path / "c.mcap"
    with McapRecorderWriter(str(path)) as w:
        w.write(STATE_KEY, state_payload(0), T0, -5, "dmpc.state")
        w.write(STATE_KEY, state_payload(1), T0 + 1, 2**64, "dmpc.state")
    assert [(m.log_time, m.publish_time) for m in read_messages(str(path))] == [
        (T0, T0),
        (T0 + 1, T0 + 1),
    ]


def test_unknown_schema_name_is_rejected():
    with pytest.raises(KeyError):
        schema_data("dmpc.nosuchtype")
    with pytest.raises(KeyError):
        schema_data("other.Thing")


def test_file_cut_short_recovers_flushed_chunks(tmp_path):
    """Every prefix of an unfinished file reads without error and gives back exactly the
    messages of the chunks complete in it."""
    path = tmp_path / "d.mcap"
    w, written = write_sample_file(path, flush_after=2)  # 6 messages in the first chunk
    w.flush()
    full = path.read_bytes()  # both chunks flushed, no summary: the writer "died" here
    w.finish()
    assert not read_recording_bytes(tmp_path, full).finished
    assert len(read_recording_bytes(tmp_path, full).entries) == len(written)
    counts = set()
    for cut in range(0, len(full) + 1, 7):
        rec = read_recording_bytes(tmp_path, full[:cut])
        assert [(e.topic, e.log_time, e.publish_time, e.raw) for e in rec.entries] == written[
            : len(rec.entries)
        ]
        counts.add(len(rec.entries))
    assert counts == {0, 6, len(written)}


def read_recording_bytes(tmp_path, data: bytes):
    p = tmp_path / "cut.mcap"
    p.write_bytes(data)
    return read_recording(str(p))


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from common.recording.mcap_io import McapRecorderWriter
    from helpers_recorder import state_payload
    w = McapRecorderWriter(sys.argv[1])
    for k in range(50):
        w.write("dmpc/rov0/state", state_payload(k), time.time_ns(), time.time_ns(), "dmpc.state")
    w.flush()
    for k in range(50, 60):  # never flushed: lost with the process
        w.write("dmpc/rov0/state", state_payload(k), time.time_ns(), time.time_ns(), "dmpc.state")
    print("flushed", flush=True)
    time.sleep(60)
    """
)


def test_writer_killed_before_finish(tmp_path):
    """A real writer process killed with SIGKILL after a flush: the indexed reader cannot
    read the file, the stream fallback returns every flushed message."""
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_SCRIPT, str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], WAIT_S)
        assert ready, f"writer printed nothing within {WAIT_S} s"
        assert proc.stdout.readline().strip() == "flushed"  # "" if the script died
        proc.send_signal(signal.SIGKILL)
        proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=WAIT_S)
    rec = read_recording(str(path))
    assert not rec.finished
    assert [e.data["seq"] for e in rec.entries] == list(range(50))
    assert rec.schema_of_topic() == {STATE_KEY: "dmpc.state"}
