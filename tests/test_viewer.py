"""The live view (launch.py --foxglove): a real run's viewer process served to a real
Foxglove WebSocket client; what it serves validates against Foxglove's official schemas
and is stamped with simulated time; it serves on after the run until Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import jsonschema
import pytest
from e2e import ROOT, free_port, launch_cmd, load_summary, wait_for, wait_no_processes
from fox_client import FoxgloveClient, try_connect

from common.bus.keys import FoxgloveTopics, Keys
from common.bus.messages import TYPES
from common.control.registry import SUBSYSTEM_NAMES
from common.recording import foxglove as fx

KEYS = Keys("rov0")
FOX = FoxgloveTopics(KEYS.root)
DURATION = 6.0


def validator(schema_name: str):
    schema = fx.metrics_schema() if schema_name == fx.METRICS else fx.load_schema(schema_name)
    return jsonschema.Draft202012Validator(schema)


def test_a_foxglove_client_sees_the_run_live_on_simulated_time_and_after_it(tmp_path):
    port, view = free_port(), free_port()
    out = tmp_path / "run"
    cmd = launch_cmd(out, port, "--duration", f"{DURATION:g}", "--foxglove", f"127.0.0.1:{view}")
    log = open(tmp_path / "launch.log", "w")
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)
    late = None
    try:
        ws = try_connect(f"ws://127.0.0.1:{view}", 120)
        assert ws is not None, (tmp_path / "launch.log").read_text()[-2000:]
        client = FoxgloveClient(ws)
        serving = "serves the run on ws://127.0.0.1"
        assert wait_for(lambda: serving in (tmp_path / "launch.log").read_text(), 300), (
            tmp_path / "launch.log"
        ).read_text()[-3000:]
        assert run.poll() is None  # it serves on after the run
        assert "time" in client.server_info["capabilities"]
        # -- the run's own topics, as the recording has them, while it ran ---------------
        states = [json.loads(p) for _, p in client.on(KEYS.state)]
        steps = int(round(DURATION / 0.1))
        assert len({s["seq"] for s in states}) == steps + 1  # and the final state
        assert client.schema_of(KEYS.state)["schemaName"] == "dmpc.state"
        for topic in (KEYS.thrust, KEYS.truth, KEYS.reference, *map(KEYS.plan, SUBSYSTEM_NAMES)):
            got = client.on(topic)
            assert got, topic
            mtype = TYPES[client.schema_of(topic)["schemaName"][len("dmpc.") :]]
            for _, payload in got[:20]:
                mtype.decode(payload)
        # -- simulated time: the server's clock and every message's log time --------------
        last_ns = round(DURATION * 1e9)  # the final state's
        assert client.times and max(client.times) == last_ns
        assert client.times == sorted(client.times)
        # each state at its own time: the viewer takes the run's messages in the order the
        # plant sent them (its callbacks run in Zenoh's network thread, one after another)
        log_times = [log_ns for log_ns, _ in client.on(KEYS.state)]
        own = [round(json.loads(p)["t"] * 1e9) for _, p in client.on(KEYS.state)]
        assert log_times == own
        # -- the Foxglove topics: each valid against its official schema ------------------
        drawn = {FOX.tf, FOX.pose, FOX.scene, FOX.thrusters, FOX.horizons, FOX.path}
        for topic in drawn | {FOX.reference_path, FOX.target_path, FOX.log, FOX.metrics}:
            got = client.on(topic)
            assert got, topic
            check = validator(client.schema_of(topic)["schemaName"])
            for log_ns, payload in got:
                msg = json.loads(payload)
                check.validate(msg)
                stamp = msg.get("timestamp") or msg["entities"][0]["timestamp"]
                assert log_ns == stamp["sec"] * 10**9 + stamp["nsec"] <= last_ns, topic
        metrics = [json.loads(p) for _, p in client.on(FOX.metrics)]
        assert len(metrics) == steps
        assert set(metrics[-1]["solve_ms"]) == set(SUBSYSTEM_NAMES)
        assert any("finished" in json.loads(p)["message"] for _, p in client.on(FOX.log))
        client.close()
        # -- a client that connects after the end still gets the scene --------------------
        late = FoxgloveClient(try_connect(f"ws://127.0.0.1:{view}", 10))
        assert wait_for(lambda: late.on(FOX.reference_path) and late.on(FOX.scene), 10)
        assert wait_for(lambda: late.on(FOX.tf), 10)
        assert json.loads(late.on(FOX.tf)[0][1])["child_frame_id"] == "ned"
        late.close()
        run.send_signal(signal.SIGINT)  # Ctrl-C ends the serving; the run's code stands
        assert run.wait(30) == 0, (tmp_path / "launch.log").read_text()[-3000:]
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert wait_no_processes(port) == []
    s = load_summary(out)
    assert s["completed"] and s["steps"] == steps
    # the live errors are the summary's (from the recording), step by step
    for name, key in (("path", "error_path_cm"), ("target", "error_target_cm")):
        live = max(m[key] for m in metrics)
        assert live == pytest.approx(100 * s["tracking"][name]["whole"]["max_m"], rel=1e-6)
    assert max(m["error_target_cm"] for m in metrics) < 0.1  # tracking its target


def test_a_bad_or_taken_foxglove_address_is_one_line_before_anything_starts(tmp_path):
    for address, says in (("70000", "invalid address '70000'"), ("host:", "invalid address")):
        p = subprocess.run(
            launch_cmd(tmp_path / "r", free_port(), "--foxglove", address),
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert p.returncode == 2 and says in p.stderr.strip().splitlines()[-1], p.stderr
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        p = subprocess.run(
            launch_cmd(tmp_path / "r2", free_port(), "--foxglove", str(busy)),
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    last = p.stderr.strip().splitlines()[-1]
    assert p.returncode == 2 and f"--foxglove: cannot listen on 127.0.0.1:{busy}" in last, p.stderr
    assert "Traceback" not in p.stderr


def test_the_live_view_serves_valid_messages_only_and_never_blocks_its_caller():
    """In process, a real server and client: an invalid payload on a typed key and one on
    an unknown key are not served (counted); a full queue drops its oldest message (the
    Zenoh callback never waits)."""
    from common.bus.messages import STATE
    from viewer.core import QUEUE_MAX, LiveView

    idle = LiveView(KEYS, "127.0.0.1", free_port())
    try:
        for _ in range(QUEUE_MAX + 5):  # not started: nothing is taken from the queue
            idle.enqueue(KEYS.state, b"{}")
        assert idle.dropped == 5
    finally:
        idle.stop()
    view = LiveView(KEYS, "127.0.0.1", free_port()).start()
    try:
        client = FoxgloveClient(try_connect(view.url, 10))
        # (a client subscribes to every channel in one request, one channel at a time)
        assert wait_for(lambda: KEYS.state in view.subscribed_topics, 10)
        time.sleep(0.2)
        good = {"seq": 3, "t": 0.3, "stamp_ns": 1, "eta": [0.0] * 6, "nu": [0.0] * 6}
        view.enqueue(KEYS.state, b'{"seq": 3, "t": NaN}')
        view.enqueue(f"{KEYS.root}/debug/blob", b"{}")
        view.enqueue(KEYS.state, STATE.encode({**good, "final": False}))
        assert wait_for(lambda: client.on(KEYS.state), 10)
        time.sleep(0.3)
        [(log_ns, payload)] = client.on(KEYS.state)
        assert json.loads(payload)["seq"] == 3 and log_ns == 300_000_000
        assert view.rejected == 2 and view.served == 1
        assert client.times == [300_000_000]
        client.close()
    finally:
        view.stop()
