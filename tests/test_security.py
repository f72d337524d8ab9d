"""A secure run (--secure DIR): mutual TLS on every link and the router's deny-by-default
access rules, with real processes over real Zenoh sessions, attacked while it runs."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID
from e2e import ROOT, free_port, launch_cmd, load_summary, wait_for, wait_no_processes
from helpers_recorder import plan_payload

from common.bus.keys import ROLES, Keys
from common.bus.messages import EVENT, STATE, decode_on_key
from common.recording.mcap_io import read_recording, read_run
from common.reference.path import HelixPath
from common.security import access
from common.security.certs import cert_roles, common_name, role_files, write_certs
from common.security.tls import Secure

KEYS = Keys("rov0")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    write_certs(d, ["rov0", "rov1"])
    return d


def test_certs_name_their_role_and_keep_their_keys_private(certs):
    for robot in ("rov0", "rov1"):
        for role in cert_roles():
            pem, key = role_files(certs, role, robot)
            cert = x509.load_pem_x509_certificate(pem.read_bytes())
            cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
            assert cn == common_name(role, robot) and role in cn and robot in cn
            assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert (certs / "ca.pem").is_file() and (certs / "rov1" / "surge.pem").is_file()


def test_certs_command_and_its_bad_input(tmp_path):
    def certs_cmd(*args):
        return subprocess.run(
            [sys.executable, str(ROOT / "launch.py"), "certs", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )

    ok = certs_cmd("--out", str(tmp_path / "c"), "--host", "10.0.0.1", "--host", "rov.local")
    assert ok.returncode == 0, ok.stderr
    router = x509.load_pem_x509_certificate((tmp_path / "c" / "router.pem").read_bytes())
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "rov.local" in sans.get_values_for_type(x509.DNSName)
    assert [str(a) for a in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.0.0.1"]
    for args in (["--out", str(tmp_path / "d"), "--host", "bad host!"], ["--robot", "x"]):
        bad = certs_cmd(*args)
        assert bad.returncode == 2 and "Traceback" not in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def secure_cmd(out, port: int, certs, *args) -> list:
    """launch.py's command line of a secure run listening on tls/127.0.0.1:<port>."""
    cmd = launch_cmd(out, port, "--secure", str(certs), *args)
    cmd[cmd.index("--listen") + 1] = f"tls/127.0.0.1:{port}"
    return cmd


def test_a_secure_run_without_certificates_is_refused_before_it_starts(tmp_path):
    p = subprocess.run(
        secure_cmd(tmp_path / "run", free_port(), tmp_path / "none"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "no " in p.stderr and "launch.py certs --out" in p.stderr.strip().splitlines()[-1]


def test_the_access_table_covers_every_role_and_only_its_own_keys():
    rules = access.access_control(["rov0"])
    assert rules["default_permission"] == "deny"
    for role in ROLES:
        pub, sub = access.role_keys(role, "rov0")
        assert f"dmpc/rov0/event/{role}" in pub and f"dmpc/rov0/heartbeat/{role}" in pub
        assert all(k.startswith("dmpc/rov0/") for k in pub + sub)
        others = [f"dmpc/rov0/plan/{c}" for c in ("surge", "yaw") if c != role]
        assert not set(others) & set(pub)
    assert access.role_keys("recorder", "rov0")[0] == [
        "dmpc/rov0/event/recorder",
        "dmpc/rov0/heartbeat/recorder",
    ]


def session_as(certs, role: str, port: int, robot: str = "rov0", secure: bool = True):
    """A client session of ``role`` (of ``robot``'s certificates) to the run's router."""
    from common.bus.transport import make_config

    conf = make_config(
        connect=[f"tls/127.0.0.1:{port}"],
        secure=Secure(str(certs), role, robot) if secure else None,
    )
    if not secure:  # TLS, but no certificate of its own
        conf.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem"))
        )
    return zenoh.open(conf)


SPOOF = "spoofed"


def spoofed_state(k: int) -> bytes:
    x = [5.0, 5.0, 5.0, 0.0, 0.0, 0.0]
    return STATE.encode(
        {"seq": k, "t": round(0.1 * k, 9), "eta": x, "nu": [0.0] * 6, "final": False}
    )


def probe(source: str) -> bytes:
    msg = {"seq": 0, "t": 0.0, "source": source, "level": "info", "kind": "probe", "text": SPOOF}
    return EVENT.encode(msg)


def test_a_secure_run_tracks_and_denies_what_a_role_may_not_publish(tmp_path, certs):
    """--secure, lockstep, 16 s: it tracks as an open run does. While it runs, a client
    without a certificate cannot connect (a line in the router's log); the yaw certificate
    publishing surge's plans for every state it sees, the recorder's publishing states and
    rov1's plant publishing rov0's state reach no subscriber: the recording, the plant's
    applied inputs and the state the controllers saw show none of it. What each may publish
    (its own event) is delivered: the rules are not merely closed."""
    out = tmp_path / "run"
    port = free_port()
    err_path = tmp_path / "launch.err"
    cmd = secure_cmd(out, port, certs, "--duration", "16")
    with open(err_path, "w") as err:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    sent = {"plan": 0, "state": 0}
    try:
        assert wait_for(lambda: "processes ready" in err_path.read_text(), 120), (
            err_path.read_text()[-3000:]
        )
        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError):
            session_as(certs, "yaw", port, secure=False).close()
        refused_s = time.monotonic() - t0
        with (
            session_as(certs, "yaw", port) as yaw,
            session_as(certs, "recorder", port) as rec,
            session_as(certs, "plant", port, robot="rov1") as other,
        ):
            lock = threading.Lock()

            def on_state(sample):  # the attack: a plan of surge's for each step, at once
                msg = decode_on_key(str(sample.key_expr), sample.payload)
                k = msg["seq"]
                payload = json.loads(plan_payload(k, "surge", horizon=6))
                payload.update(t=msg["t"], status=SPOOF, u=[40.0] * 6)
                with lock:
                    yaw.put(KEYS.plan("surge"), json.dumps(payload).encode())
                    rec.put(KEYS.state, spoofed_state(k + 1))
                    other.put(KEYS.state, spoofed_state(k + 1))
                    sent["plan"] += 1
                    sent["state"] += 2

            sub = yaw.declare_subscriber(KEYS.state, on_state)
            yaw.put(KEYS.event("yaw"), probe("yaw"))
            rec.put(KEYS.event("recorder"), probe("recorder"))
            assert wait_for(lambda: p.poll() is not None, 120)
            sub.undeclare()
        stdout, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    err = err_path.read_text()
    assert p.returncode == 0, err[-3000:]
    assert wait_no_processes(port) == []
    assert sent["plan"] >= 60, sent  # it saw the states: the attack ran all along
    assert refused_s < 5.0
    # the router's log has the refused connection
    assert "CertificateRequired" in err or "no certificates" in err, err[-3000:]
    entries = read_recording(str(out / "run.mcap")).entries
    # (what came over the bus: the recorder's Log view of an event is not a delivery)
    raw = [m for m in entries if SPOOF.encode() in m.raw and "/foxglove/" not in m.topic]
    assert sorted({m.topic for m in raw}) == [KEYS.event("recorder"), KEYS.event("yaw")], [
        (m.topic, m.raw[:80]) for m in raw
    ]
    valid = read_run(out).messages(valid_only=True)
    surge_plans = [m.data for m in valid if m.topic == KEYS.plan("surge")]
    assert surge_plans and all(pl["status"] != SPOOF for pl in surge_plans)
    thrusts = [m.data for m in valid if m.topic == KEYS.thrust]
    assert thrusts and not any(np.isclose(th["u_cmd"][0], 40.0) for th in thrusts)
    states = [m.data for m in valid if m.topic == KEYS.state]
    assert states and not any(s["eta"][:3] == [5.0, 5.0, 5.0] for s in states)
    s = load_summary(out)
    assert s["completed"] and s["errors"] == [] and s["deadline_misses"] == 0
    # every process read what the access table lets it read, and nothing else
    ready = [m.data for m in valid if "/event/" in m.topic and m.data["kind"] == "ready"]
    assert len({r["source"] for r in ready}) == 8
    for r in ready:
        assert set(r["data"]["subscriptions"]) <= set(access.role_keys(r["source"], "rov0")[1])
    truth = [m.data for m in valid if m.topic == KEYS.truth]
    t = np.array([x["t"] for x in truth])
    e = np.linalg.norm(np.array([x["eta"][:3] for x in truth]) - HelixPath().position(t), axis=1)[
        t >= 10
    ]
    assert float(np.sqrt(np.mean(e**2))) <= 0.0003  # 0.019 cm, as the open run (ideal)


def test_zenoh_drops_a_put_outside_the_rules_before_any_subscriber(tmp_path, certs):
    """At the bus alone, no run: a router with the run's rules; the recorder's certificate
    (reads everything) gets surge's plan, and not yaw's put on plan/surge nor the
    recorder-certificate's own put on state."""
    from common.bus.transport import make_config

    port = free_port()
    conf = make_config(
        listen=[f"tls/127.0.0.1:{port}"],
        mode="router",
        secure=Secure(str(certs), "router"),
        access=access.access_control(["rov0"]),
    )
    with zenoh.open(conf):
        with (
            session_as(certs, "recorder", port) as reader,
            session_as(certs, "recorder", port) as rec,
            session_as(certs, "surge", port) as surge,
            session_as(certs, "yaw", port) as yaw,
        ):
            got = []
            sub = reader.declare_subscriber(KEYS.all, lambda s: got.append(str(s.key_expr)))
            time.sleep(0.5)
            for _ in range(5):
                surge.put(KEYS.plan("surge"), b"1")
                yaw.put(KEYS.plan("surge"), b"2")
                rec.put(KEYS.state, b"3")
                yaw.put("dmpc/rov1/plan/yaw", b"4")
            assert wait_for(lambda: len(got) >= 5, 5.0)
            time.sleep(0.5)
            sub.undeclare()
    assert got == [KEYS.plan("surge")] * 5


def test_certificate_files_absent_for_a_role_is_one_line(tmp_path, certs):
    """A child whose certificate is missing stops with a one-line error naming the file."""
    import shutil

    d = tmp_path / "c"
    shutil.copytree(certs, d)
    (d / "pitch.key").unlink()
    p = subprocess.run(
        secure_cmd(tmp_path / "run", free_port(), d),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "pitch.key" in p.stderr.strip().splitlines()[-1]
    tcp = launch_cmd(tmp_path / "run2", free_port(), "--secure", str(certs))
    tcp[tcp.index("--listen") + 1] = tcp[tcp.index("--listen") + 1].replace("tls/", "tcp/")
    plain = subprocess.run(  # a secure run's endpoints are TLS
        tcp,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert plain.returncode == 2 and "is not TLS" in plain.stderr.strip().splitlines()[-1]
