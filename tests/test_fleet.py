"""Several robots on one network: a fleet's router ('launch.py router') with the access
rules of two robots, and two runs on it at once (--router, --secure), real processes over
real Zenoh sessions; each tracks as alone, records only its own robot, and one robot's
certificates cannot publish under the other's keys."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from e2e import ROOT, free_port, load_summary, wait_for, wait_no_processes
from helpers_recorder import plan_payload

from common.bus.keys import Keys
from common.bus.messages import EVENT
from common.bus.transport import make_config
from common.recording.mcap_io import read_recording
from common.reference.path import HelixPath
from common.security.certs import write_certs
from common.security.tls import Secure

SPOOF = "cross-robot"


def event(source: str) -> bytes:
    msg = {"seq": 0, "t": 0.0, "source": source, "level": "info", "kind": "probe", "text": SPOOF}
    return EVENT.encode(msg)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The fleet's router (its own process), with the certificates of rov0 and rov1."""
    d = tmp_path_factory.mktemp("fleet")
    certs = d / "certs"
    write_certs(certs, ["rov0", "rov1"])
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    log = open(d / "router.log", "w+")
    cmd = [sys.executable, str(ROOT / "launch.py"), "router", "--listen", endpoint,
           "--secure", str(certs), "--robot", "rov0", "--robot", "rov1"]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_for(lambda: "listening on" in (d / "router.log").read_text(), 30), (
            d / "router.log"
        ).read_text()
        yield {
            "certs": certs,
            "endpoint": endpoint,
            "port": port,
            "dir": d,
            "log": d / "router.log",
        }
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        log.close()
    assert p.returncode == 0, (d / "router.log").read_text()[-2000:]


def run_cmd(fleet, robot: str, out, duration: float) -> list:
    return [sys.executable, str(ROOT / "launch.py"), "--router", fleet["endpoint"],
            "--secure", str(fleet["certs"]), "--robot", robot, "--duration", f"{duration:g}",
            "--out", str(out), "--quiet"]  # fmt: skip


def test_two_robots_share_one_router_each_tracking_as_alone(fleet, tmp_path):
    """rov0 and rov1, 15 s each, at once on one router: both complete and track as a run
    alone (0.019 cm RMS from 10 s, ideal), each recording holds its own robot's keys only,
    and rov1's yaw certificate publishing rov0's yaw plans and events reaches none of
    rov0's subscribers (rov0's recording has none of it), while its own event reaches
    rov1's."""
    procs = {}
    for robot in ("rov0", "rov1"):
        err = open(tmp_path / f"{robot}.err", "w")
        procs[robot] = subprocess.Popen(
            run_cmd(fleet, robot, tmp_path / robot, 15), cwd=ROOT, stdout=subprocess.DEVNULL,
            stderr=err, text=True,
        )  # fmt: skip
    sent = 0
    try:
        assert wait_for(
            lambda: all("processes ready" in (tmp_path / f"{r}.err").read_text() for r in procs),
            180,
        )
        conf = make_config(
            connect=[fleet["endpoint"]], secure=Secure(str(fleet["certs"]), "yaw", "rov1")
        )
        with zenoh.open(conf) as other:
            k0 = Keys("rov0")
            time.sleep(0.5)
            other.put(Keys("rov1").event("yaw"), event("yaw"))  # its own: delivered
            while any(p.poll() is None for p in procs.values()) and sent < 2000:
                plan = json.loads(plan_payload(sent % 300, "yaw", horizon=6))
                plan.update(t=round(0.1 * (sent % 300), 9), status=SPOOF)
                other.put(k0.plan("yaw"), json.dumps(plan).encode())
                other.put(k0.event("yaw"), event("yaw"))
                sent += 1
                time.sleep(0.02)
        for p in procs.values():
            p.wait(240)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for robot, p in procs.items():
        assert p.returncode == 0, (tmp_path / f"{robot}.err").read_text()[-3000:]
    assert wait_no_processes(fleet["port"], ignore="launch.py router") == []
    assert sent >= 100
    for robot in ("rov0", "rov1"):
        rec = read_recording(str(tmp_path / robot / "run.mcap"))
        assert rec.finished
        topics = {e.topic for e in rec.entries}
        assert all(t.startswith(f"dmpc/{robot}/") for t in topics), sorted(topics)[:5]
        # (what came over the bus: the recorder's Log view of an event is not a delivery)
        spoofed = [
            e.topic for e in rec.entries if SPOOF.encode() in e.raw and "/foxglove/" not in e.topic
        ]
        assert spoofed == ([] if robot == "rov0" else ["dmpc/rov1/event/yaw"]), spoofed
        s = load_summary(tmp_path / robot)
        assert s["completed"] and s["errors"] == [] and s["deadline_misses"] == 0
        truth = [e.data for e in rec.entries if e.topic == f"dmpc/{robot}/truth"]
        t = np.array([x["t"] for x in truth])
        pos = np.array([x["eta"][:3] for x in truth])
        err = np.linalg.norm(pos - HelixPath().position(t), axis=1)[t >= 10]
        rms = float(np.sqrt(np.mean(err**2)))
        print(f"\n{robot}: RMS from 10 s {100 * rms:.4f} cm")
        assert rms <= 0.0003  # measured 0.0193 cm over 10-15 s (2026-12-21), as alone
        # Foxglove: the body frame carries the robot's name, so the two overlay
        frames = {
            e.data["child_frame_id"] for e in rec.entries if e.topic == f"dmpc/{robot}/foxglove/tf"
        }
        assert frames == {"ned", f"{robot}/base_link"}


def test_a_run_on_the_router_with_another_fleets_ca_is_refused(fleet, tmp_path):
    """A client whose certificate another CA signed cannot connect to the fleet's router."""
    other = tmp_path / "other"
    write_certs(other, ["rov0"])
    conf = make_config(connect=[fleet["endpoint"]], secure=Secure(str(other), "plant", "rov0"))
    # it trusts its own CA, not the fleet's: both ends refuse
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()
