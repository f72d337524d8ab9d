"""The recording read by Foxglove's own reader (@mcap/core, node) and every foxglove.*
message validated against @foxglove/schemas (tests/js/check_mcap.mjs).

Needs node and ``npm ci --prefix tests/js``; skipped without them locally, failed in CI
(CI=true), where .ci/run installs them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess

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
)

from common.bus.keys import Keys
from common.recording.foxglove import FoxgloveTopics
from common.recording.mcap_io import McapRecorderWriter
from recorder.core import Recorder

JS_DIR = ROOT / "tests" / "js"
KEYS = Keys("rov0")
FOX = FoxgloveTopics(KEYS.root)


def node_or_skip() -> str:
    node = shutil.which("node")
    missing = None
    if node is None:
        missing = "node not on PATH"
    elif not (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        missing = "tests/js/node_modules missing: run npm ci --prefix tests/js"
    if missing:
        if os.environ.get("CI"):
            pytest.fail(missing)
        pytest.skip(missing)
    return node


def run_check(path) -> tuple[int, dict | None, str]:
    node = node_or_skip()
    proc = subprocess.run(
        [node, str(JS_DIR / "check_mcap.mjs"), str(path)],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    summary = json.loads(proc.stdout) if proc.stdout.strip() else None
    return proc.returncode, summary, proc.stderr


def record_offline(path, steps: int = 30) -> None:
    """A recording made by the recorder's own writing path (``Recorder.handle``), no Zenoh."""
    writer = McapRecorderWriter(str(path))
    rec = Recorder(KEYS, writer)
    t = 1_700_000_000_000_000_000
    samples = [(KEYS.path, path_payload())]
    for k in range(steps):
        samples += [
            (KEYS.state, state_payload(k)),
            (KEYS.plan("surge"), plan_payload(k)),
            (KEYS.thrust, thrust_payload(k)),
        ]
    samples += [
        (KEYS.state, b"not json"),
        (KEYS.thrust, b'{"seq": -1}'),
        (KEYS.event("plant"), event_payload("finished")),
    ]
    for i, (key, payload) in enumerate(samples):
        rec.handle(key, payload, t + i * 1_000_000)
    rec.write_derived(rec.deriver.on_finish(), t + len(samples) * 1_000_000)
    writer.finish()


def test_offline_recording_reads_and_validates_in_node(tmp_path):
    path = tmp_path / "offline.mcap"
    record_offline(path)
    code, summary, err = run_check(path)
    assert code == 0, (summary, err)
    assert summary["ok"] and summary["errors"] == []
    assert summary["messages"] == summary["statistics_messages"]
    assert {
        "foxglove.FrameTransform",
        "foxglove.PoseInFrame",
        "foxglove.PosesInFrame",
        "foxglove.SceneUpdate",
    } <= set(summary["schemas"])
    topics = summary["topics"]
    assert topics[FOX.pose] == {
        "messages": 30,
        "schema": "foxglove.PoseInFrame",
        "message_encoding": "json",
    }
    assert topics[FOX.tf]["messages"] == 31 and topics[FOX.scene]["messages"] == 1
    assert topics[KEYS.state]["messages"] == 31 and topics[KEYS.state]["schema"] == "dmpc.state"
    fox_total = sum(t["messages"] for t in topics.values() if t["schema"].startswith("foxglove."))
    assert summary["foxglove_validated"] == fox_total
    # the step metrics: our own schema, every message valid against it (none in dmpc_invalid)
    assert topics[FOX.metrics]["schema"] == "dmpc.metrics" and topics[FOX.metrics]["messages"] > 0
    # the kept malformed payloads are reported, not fatal
    assert summary["not_json"] == {KEYS.state: 1}
    assert summary["dmpc_invalid"] == {KEYS.thrust: 1}


def test_recorder_process_output_reads_and_validates_in_node(tmp_path):
    node_or_skip()
    block = zenoh.CongestionControl.BLOCK
    with recording_session(tmp_path) as (session, proc, out):
        session.put(KEYS.path, path_payload(), congestion_control=block)
        for k in range(15):
            session.put(KEYS.state, state_payload(k), congestion_control=block)
        session.put(KEYS.event("plant"), event_payload("finished"), congestion_control=block)
        _, err = proc.communicate(timeout=WAIT_S)
        assert proc.returncode == 0, err
    code, summary, err = run_check(out)
    assert code == 0, (summary, err)
    assert summary["topics"][FOX.pose]["messages"] == 15
    assert summary["topics"][FOX.path]["messages"] == 3  # states 0, 10 and the end


def test_invalid_foxglove_message_fails_the_check(tmp_path):
    path = tmp_path / "bad.mcap"
    with McapRecorderWriter(str(path)) as w:
        w.write_json(
            FOX.tf,
            {"parent_frame_id": "ned", "child_frame_id": "rov0/base_link"},
            1,
            1,
            "foxglove.FrameTransform",
        )
    code, summary, _ = run_check(path)
    assert code == 1 and not summary["ok"]
    assert any("foxglove.FrameTransform" in e and "timestamp" in e for e in summary["errors"])


def test_unfinished_file_is_a_read_error(tmp_path):
    path = tmp_path / "unfinished.mcap"
    w = McapRecorderWriter(str(path))
    w.write(KEYS.state, state_payload(0), 1, 1, "dmpc.state")
    w.flush()  # never finished
    code, summary, err = run_check(path)
    assert code == 2 and summary is None and "cannot read" in err
    w.finish()
