"""launch.py replay: a recording back onto a real Zenoh bus, into a fresh recorder process,
which records the same messages again."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from e2e import ROOT, free_port, run_launch, wait_for
from fox_client import FoxgloveClient, try_connect
from helpers_recorder import WAIT_S, recording_session

from common.bus.keys import Keys
from common.bus.messages import EVENT
from common.recording.mcap_io import McapRecorderWriter, read_recording, read_run
from recorder.replay import RECORDER_TOPICS


def bus_payloads(entries) -> dict:
    """topic -> payloads in order, of the messages that came over the bus, but for the
    recorder's own (its ready event and heartbeats: a fresh recorder has its own)."""
    out: dict = {}
    for e in entries:
        own = e.topic.endswith("/recorder")  # event/recorder, heartbeat/recorder
        if not own and not any(part in e.topic for part in RECORDER_TOPICS):
            out.setdefault(e.topic, []).append(e.raw)
    return out


#: simulated s of the run both replay tests replay (lockstep)
RUN_S = 10


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One lockstep run of ``RUN_S`` s, its recording replayed by the tests below."""
    run = tmp_path_factory.mktemp("replayed") / "run"
    p, _ = run_launch(run, "--duration", str(RUN_S))
    assert p.returncode == 0, p.stderr[-2000:]
    return run


def test_a_replayed_run_records_the_same_messages_at_the_rate_asked(recorded, tmp_path):
    """A 10 s lockstep run, replayed at --rate 4 into a fresh recorder: the same messages
    on every topic of the bus, payloads identical and in the same order, in about a
    quarter of the time they took to come; the new recorder derives its Foxglove topics
    again (and finishes on the replayed end of the run)."""
    run = recorded
    original = read_run(run)
    received = [e.publish_time for e in original.entries]
    span_s = (max(received) - min(received)) / 1e9
    (tmp_path / "again").mkdir()
    with recording_session(tmp_path / "again") as (_session, proc, out):
        port = proc.args[proc.args.index("--connect") + 1]
        t0 = time.monotonic()
        r = subprocess.run(
            [sys.executable, str(ROOT / "launch.py"), "replay", str(run), "--rate", "4",
             "--connect", port],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        took = time.monotonic() - t0
        assert r.returncode == 0, r.stderr[-2000:]
        assert proc.wait(WAIT_S) == 0  # the replayed "finished" event ends it
    again = read_recording(str(out))
    want, got = bus_payloads(original.entries), bus_payloads(again.entries)
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in want.items()}
    assert got == want
    fox = [e for e in again.entries if "/foxglove/" in e.topic]
    # one pose per state that came (a lockstep re-send included), as in the original
    states_in = [e for e in original.entries if e.topic.endswith("/state")]
    assert (
        len([e for e in fox if e.topic.endswith("/foxglove/pose")])
        == len(states_in)
        >= 10 * RUN_S + 1
    )
    # at --rate 4: paced to a quarter of the time the messages took to come, never faster;
    # the upper bound only says it did not hang (start-up on a loaded machine took 28 s
    # for a 14 s replay: a wall-clock bound tighter than that belongs to a realtime test)
    assert span_s / 4 * 0.9 <= took <= span_s / 4 + 60, (took, span_s)
    assert "done:" in r.stderr


def _event(source: str, kind: str, stamp: int) -> bytes:
    msg = {"seq": 400, "t": 40.0, "stamp_ns": stamp, "source": source, "level": "info"}
    return EVENT.encode({**msg, "kind": kind, "text": f"{source} {kind}"})


def test_what_comes_after_the_runs_end_is_recorded_until_the_replay_has_left(tmp_path):
    """In a run the planner's last window comes after the plant's finished event, and the
    recorder records on until every process has left. Replayed, the replay is the process
    it waits for (its liveliness token): a message 1.5 s after the replayed end, five times
    the recorder's linger, is recorded too."""
    keys = Keys("rov0")
    (tmp_path / "run").mkdir()
    t0 = time.time_ns()
    with McapRecorderWriter(str(tmp_path / "run" / "run.mcap")) as w:
        for dt, (source, kind) in ((0.0, ("plant", "finished")), (1.5, ("planner", "late"))):
            at = t0 + int(dt * 1e9)
            w.write(keys.event(source), _event(source, kind, at), at, at, "dmpc.event")
    (tmp_path / "again").mkdir()
    with recording_session(tmp_path / "again") as (_session, proc, out):
        port = proc.args[proc.args.index("--connect") + 1]
        r = subprocess.run(
            [sys.executable, str(ROOT / "launch.py"), "replay", str(tmp_path / "run"),
             "--connect", port],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        assert proc.wait(WAIT_S) == 0
    kinds = [e.data["kind"] for e in read_recording(str(out)).entries if "/event/p" in e.topic]
    assert kinds == ["finished", "late"], kinds


def test_a_replay_served_to_foxglove_alone_shows_the_run_as_its_recording_has_it(
    recorded, tmp_path
):
    """replay --foxglove, no bus: a Foxglove client gets every state of the recording, on
    its simulated time, with the Foxglove topics derived again (one pose a state); the
    replay serves on after the end until Ctrl-C."""
    run = recorded
    keys = Keys("rov0")
    entries = read_run(run).entries
    states = [e.data for e in entries if e.topic == keys.state]
    steps = sum(e.topic == keys.thrust for e in entries)  # a busy plant may re-send a state
    view = free_port()
    log = open(tmp_path / "replay.log", "w")
    replay = subprocess.Popen(
        [sys.executable, str(ROOT / "launch.py"), "replay", str(run), "--rate", "4",
         "--foxglove", str(view)],
        cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        client = FoxgloveClient(try_connect(f"ws://127.0.0.1:{view}", 60))
        text = lambda: (tmp_path / "replay.log").read_text()  # noqa: E731
        assert wait_for(lambda: "serves on ws://127.0.0.1" in text(), 120), text()
        assert wait_for(lambda: len(client.on(keys.state)) >= len(states), 10)
        got = [json.loads(payload) for _, payload in client.on(keys.state)]
        assert got == states
        assert [t for t, _ in client.on(keys.state)] == [round(s["t"] * 1e9) for s in states]
        assert len(client.on(keys.foxglove.pose)) == len(states)
        assert len(client.on(keys.foxglove.metrics)) == steps  # one each applied step
        client.close()
        replay.send_signal(signal.SIGINT)
        assert replay.wait(20) == 0, text()
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait()


def test_replay_refuses_bad_input_in_one_line(tmp_path):
    for args, says in (
        ([str(tmp_path / "none"), "--connect", "tcp/127.0.0.1:1"], "no recording"),
        ([str(tmp_path), "--connect", "tcp/127.0.0.1:1", "--rate", "0"], "--rate"),
        ([str(tmp_path)], "say where to publish"),
        ([str(tmp_path), "--foxglove", "0"], "invalid address '0'"),
    ):
        r = subprocess.run(
            [sys.executable, str(ROOT / "launch.py"), "replay", *args],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, (args, r.stderr)
