"""Roles on other hosts: launch.py --remote and launch.py join, with real processes over
real Zenoh sessions, first on one host (loopback), then across network namespaces joined
by veth links that the test creates (root only: elsewhere those tests skip)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from e2e import ROOT, command_lines, free_port, load_summary, missed_deadlines, wait_for
from netns import hosts, in_ns, link, netns_available

from common.recording.mcap_io import read_recording
from common.reference.path import HelixPath
from common.security.certs import write_certs

PY = sys.executable
pytestmark = pytest.mark.latency  # distributed: part of pytest -m latency


def launch(*args) -> list:
    return [PY, str(ROOT / "launch.py"), *args]


def start(cmd, log_path, netns: str | None = None) -> subprocess.Popen:
    if netns is not None:
        cmd = ["ip", "netns", "exec", netns, *cmd]
    log = open(log_path, "w")
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)


def stop_all(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def left_on(port: int, timeout: float = 10.0) -> list[str]:
    """Command lines of processes still using the run's port."""
    deadline = time.monotonic() + timeout
    while True:
        left = [c for c in command_lines().values() if f":{port}" in c and "pytest" not in c]
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.1)


def rms_from_truth(mcap) -> float:
    rec = read_recording(str(mcap))
    truth = [e.data for e in rec.entries if e.topic.endswith("/truth")]
    t = np.array([x["t"] for x in truth])
    e = np.linalg.norm(np.array([x["eta"][:3] for x in truth]) - HelixPath().position(t), axis=1)
    return float(np.sqrt(np.mean(e[t >= 10] ** 2)))


def test_roles_joined_from_another_host_take_part_and_are_supervised_there(tmp_path):
    """launch.py --remote pitch,yaw waits for them; launch.py join starts them with the
    run's own settings (rounds and a round tolerance it was not told), supervises them
    (yaw SIGKILLed mid-run is restarted by join: an event of the run), and stops when the
    run ends. The run tracks as one on one host does."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = start(
        launch("--remote", "pitch,yaw", "--listen", ep, "--duration", "15", "--round-tol", "0.02",
               "--rounds", "4", "--out", str(tmp_path / "run"), "--quiet"),
        tmp_path / "launch.log",
    )  # fmt: skip
    join = start(
        launch("join", "--roles", "pitch,yaw", "--connect", ep, "--out", str(tmp_path / "j")),
        tmp_path / "join.log",
    )
    try:
        assert wait_for(lambda: "processes ready" in (tmp_path / "launch.log").read_text(), 120)
        text = (tmp_path / "launch.log").read_text()
        assert "waiting for pitch, yaw from other hosts" in text and "all 8 processes" in text
        yaw = [
            pid
            for pid, c in command_lines().items()
            if "-m agents yaw" in c and ep in c and "--round-tol 0.02" in c and "--rounds 4" in c
        ]
        assert len(yaw) == 1, "yaw not started with the run's settings"
        time.sleep(2.0)
        os.kill(yaw[0], signal.SIGKILL)
        assert run.wait(180) == 0, (tmp_path / "launch.log").read_text()[-3000:]
        assert join.wait(60) == 0, (tmp_path / "join.log").read_text()[-3000:]
    finally:
        stop_all([run, join])
    assert left_on(port) == []
    assert (tmp_path / "j" / "logs" / "yaw.log").is_file()
    s = load_summary(tmp_path / "run")
    assert s["completed"] and s["errors"] == []
    assert [(r["role"], r["reason"]) for r in s["restarts"]] == [("yaw", "killed by SIGKILL")]
    rms = rms_from_truth(tmp_path / "run" / "run.mcap")
    print(f"\nRMS from 10 s {100 * rms:.4f} cm")
    assert rms <= 0.0003  # measured 0.0193 cm over 10-15 s (2026-12-21)


def test_bad_remote_and_join_input_is_one_line(tmp_path):
    bad = subprocess.run(
        launch("--remote", "plant", "--out", str(tmp_path / "r")),
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "invalid --remote 'plant'" in bad.stderr.strip().splitlines()[-1]
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = start(
        launch("--remote", "pitch", "--listen", ep, "--duration", "5", "--startup-timeout", "15",
               "--out", str(tmp_path / "run"), "--quiet"),
        tmp_path / "launch.log",
    )  # fmt: skip
    try:
        wrong = subprocess.run(
            launch("join", "--roles", "surge", "--connect", ep, "--timeout", "30"),
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert wrong.returncode == 2, wrong.stderr
        assert "does not wait for surge" in wrong.stderr.strip().splitlines()[-1]
        # nobody joins: the run fails after its start-up timeout, naming the missing role
        assert run.wait(90) == 1
    finally:
        stop_all([run])
    assert "not ready after 15 s: pitch" in (tmp_path / "launch.log").read_text()
    nobody = subprocess.run(
        launch("join", "--roles", "pitch", "--connect", ep, "--timeout", "2"),
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert nobody.returncode == 2 and "Traceback" not in nobody.stderr


# -- across network namespaces ---------------------------------------------------------------


@pytest.fixture(scope="module")
def three_hosts():
    """Namespaces a (plant, router, recorder), b and c, linked a-b and a-c (netns.py)."""
    why = netns_available()
    if why:
        pytest.skip(why)
    with hosts() as h:
        yield h


#: the split of every test across namespaces: b and c join these roles
JOINED = (("b", "surge,heave,roll"), ("c", "pitch,yaw"))


def split_run(h, tmp_path, *args) -> tuple[subprocess.Popen, list, int]:
    """A --secure run split over the namespaces: plant, router and recorder in a (launch.py),
    the roles of ``JOINED`` joined from b and c. Returns (launch, joins, port)."""
    certs = tmp_path / "certs"
    write_certs(certs, ["rov0"], hosts=list(h["hub"].values()))
    port = free_port()
    run = start(
        in_ns(h, "a", launch("--secure", str(certs), "--listen", f"tls/0.0.0.0:{port}",
                             "--remote", ",".join(r for _, r in JOINED),
                             "--out", str(tmp_path / "run"), "--quiet", *args)),
        tmp_path / "launch.log",
    )  # fmt: skip
    joins = [
        start(
            in_ns(
                h,
                host,
                launch(
                    "join",
                    "--roles",
                    roles,
                    "--connect",
                    f"tls/{h['hub'][host]}:{port}",
                    "--secure",
                    str(certs),
                    "--out",
                    str(tmp_path / host),
                ),
            ),
            tmp_path / f"join-{host}.log",
        )  # fmt: skip
        for host, roles in JOINED
    ]
    return run, joins, port


def finish(run, joins, port, tmp_path, timeout: float = 240) -> dict:
    """Wait for the split run and its joined hosts to end (each exit code 0), check that
    nothing is left, and return the run's summary."""
    try:
        assert run.wait(timeout) == 0, (tmp_path / "launch.log").read_text()[-3000:]
        for j, (host, _) in zip(joins, JOINED, strict=True):
            assert j.wait(60) == 0, (tmp_path / f"join-{host}.log").read_text()[-3000:]
    finally:
        stop_all([run, *joins])
    assert left_on(port) == []
    return load_summary(tmp_path / "run")


def test_a_secure_run_split_over_three_namespaces_tracks_as_on_one_host(tmp_path, three_hosts):
    """Plant, router and recorder in namespace a; surge, heave, roll joined from b; pitch,
    yaw from c; every link mutual TLS with the access rules (--secure); lockstep, 20 s:
    it tracks as on one host, and the summary has the per-hop latency across them."""
    run, joins, port = split_run(three_hosts, tmp_path, "--duration", "20")
    s = finish(run, joins, port, tmp_path)
    assert s["completed"] and s["errors"] == [] and s["restarts"] == []
    hops = s["latency_ms"]
    assert hops["state_hop"] and hops["plan_hop"], hops
    print(f"\nacross namespaces (TLS): state hop {hops['state_hop']}, plan hop {hops['plan_hop']}")
    assert rms_from_truth(tmp_path / "run" / "run.mcap") <= 0.0003


@pytest.mark.realtime
def test_a_secure_wall_clock_run_over_three_namespaces_misses_no_deadline(
    tmp_path, three_hosts, alone
):
    """The same split on the wall clock for 30 s: not one plan late for its deadline, the
    tracking of one host (ideal model and state; RMS over t >= 10 s as its lockstep twin),
    the per-hop latency across the namespaces in the summary."""
    run, joins, port = split_run(three_hosts, tmp_path, "--duration", "30", "--clock", "realtime")
    s = finish(run, joins, port, tmp_path)
    assert s["completed"] and s["errors"] == [] and s["restarts"] == []
    assert s["deadline_misses"] == 0, missed_deadlines(tmp_path / "run")
    assert s["safe_hold_steps"] == {}
    hops = s["latency_ms"]
    # a hop a controller a step: measured 1500 in 300 steps (2026-12-21)
    assert hops["state_hop"]["n"] >= 1000 and hops["plan_hop"]["n"] > 0, hops
    rms = rms_from_truth(tmp_path / "run" / "run.mcap")
    print(f"\nwall clock across namespaces (TLS): state hop {hops['state_hop']}; RMS {rms:.3e} m")
    assert rms <= 0.0005  # measured 0.0193 cm beside a hog, load ~10 (2026-12-21)


_RX_PROBE = """
import pathlib, sys, time, zenoh
from common.bus.transport import make_config, open_session
port = int(sys.argv[1])
router = make_config([f"tcp/127.0.0.1:{port}"], (), None, sys.argv[2])
with open_session(router) as r, open_session(make_config((), [f"tcp/127.0.0.1:{port}"])) as c:
    c.put("probe", b"x")  # a link in use: Zenoh's receiving runtime is up
    time.sleep(0.5)
    names = [p.read_text().strip() for p in pathlib.Path("/proc/self/task").glob("*/comm")]
    print(sum(n.startswith("rx-") for n in names))
"""


RX_CASES = [("router", None, 8), ("peer", None, 8), ("router", "(rx: (worker_threads: 3))", 3)]


@pytest.mark.parametrize("mode, env, want", RX_CASES)
def test_a_router_keeps_receiving_threads_for_links_that_vanish(mode, env, want):
    """Closing a link whose host vanished holds one of Zenoh's receiving threads in close()
    for up to 10 s (its sockets' SO_LINGER); with Zenoh's 2, a host cut off with two links
    stopped the router for everyone. A router (and a peer) gets 8; ZENOH_RUNTIME, Zenoh's
    own setting, still wins. Counted in a real process: /proc's thread names."""
    e = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env:
        e["ZENOH_RUNTIME"] = env
    out = subprocess.run(
        [PY, "-c", _RX_PROBE, str(free_port()), mode], cwd=ROOT, env=e,
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.split()[-1]) == want


#: the pitch/yaw host's link pulled: (seconds into the run, seconds down), the first under
#: the Zenoh lease, the second past it
CUTS = ((10.0, 2.0), (20.0, 15.0))


@pytest.mark.realtime
def test_a_cut_link_is_held_by_the_plant_and_one_past_the_lease_is_supervised(
    tmp_path, three_hosts, alone
):
    """The c namespace's link (pitch, yaw) pulled for 2 s at t = 10 s and for 15 s at
    t = 20 s of a 50 s wall-clock run. The other controllers go on untouched; the plant's
    safe hold takes pitch and yaw while their plans are out; after the short cut they come
    back by themselves, after the long one c's supervisor restarts them (the run saw them
    go: the same as a dead process), with the events in the recording. Within 2 cm of the
    path from 5 s after each cut's end (ideal model and state, helix)."""
    h = three_hosts
    run, joins, port = split_run(h, tmp_path, "--duration", "50", "--clock", "realtime")
    try:
        assert wait_for(lambda: "processes ready" in (tmp_path / "launch.log").read_text(), 180)
        t0, walls = time.monotonic(), []
        for at, length in CUTS:
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            link(h, "c", False)
            down = time.time_ns()
            time.sleep(length)
            link(h, "c", True)
            walls.append((down, time.time_ns()))
    finally:
        link(h, "c", True)
    s = finish(run, joins, port, tmp_path)
    assert s["completed"] and s["errors"] == []
    assert set(s["safe_hold_steps"]) == {"pitch", "yaw"}, s["safe_hold_steps"]
    assert sorted(r["role"] for r in s["restarts"]) == ["pitch", "yaw"], s["restarts"]
    assert all("cut off from the run" in r["reason"] for r in s["restarts"])
    rec = read_recording(str(tmp_path / "run" / "run.mcap"))
    states = sorted((e.data for e in rec.entries if e.topic.endswith("/state")), key=seq_of)
    assert [x["seq"] for x in states] == list(range(501))
    # the cuts in the run's time, from the states' wall-clock stamps
    stamp, t = np.array([x["stamp_ns"] for x in states]), np.array([x["t"] for x in states])
    cuts = [tuple(np.interp(w, stamp, t)) for w in walls]
    events = [e.data for e in rec.entries if "/event/" in e.topic]
    for c in ("pitch", "yaw"):
        mine = [e for e in events if e["source"] == "plant" and e["text"].startswith(f"{c}:")]
        kinds = [(e["kind"], e["t"]) for e in mine if e["kind"] in ("fallback", "recovered")]
        n = len(kinds) // 2
        assert [k for k, _ in kinds] == ["fallback", "recovered"] * n and n >= 2, kinds
        holds = list(zip([t for _, t in kinds[::2]], [t for _, t in kinds[1::2]], strict=True))
        (d1, u1), (d2, u2) = cuts
        # each cut: held from within 1.5 s of it, released only once the link is back; after
        # the long one the old process may plan for a moment before its host restarts it
        # (a hold, then the successor's release), every such hold after the link is back
        assert d1 <= holds[0][0] <= d1 + 1.5 and u1 <= holds[0][1] < d2, (c, cuts, holds)
        assert d2 <= holds[1][0] <= d2 + 1.5 and u2 <= holds[1][1], (c, cuts, holds)
        assert all(u2 <= a for a, _ in holds[2:]), (c, cuts, holds)
    assert any(
        e["kind"] == "restart" and e["source"] == "supervisor" and "cut off" in e["text"]
        for e in events
    )
    e = np.linalg.norm(np.array([x["eta"][:3] for x in states]) - HelixPath().position(t), axis=1)
    (d1, u1), (d2, u2) = cuts
    during = e[(t >= d1) & (t < u2 + 5.0)]
    after = [e[(t >= u1 + 5.0) & (t < d2)], e[t >= u2 + 5.0]]
    print(
        f"\nmax error against the path: {100 * during.max():.3f} cm from the first cut to 5 s"
        f" after the second; then {100 * after[0].max():.3f} and {100 * after[1].max():.3f} cm"
    )
    # the held axes follow the target meanwhile (held level and still instead, the robot
    # went 23 cm off the path in the long cut), and it tracks 5 s after each: measured
    # 0.021 cm at most from the first cut to 5 s after the second, 0.019 cm after each
    # (beside a hog, load ~10, 2026-12-21; the same as the 75 s run of 2026-12-18)
    assert during.max() <= 0.0006 and max(a.max() for a in after) <= 0.0005
    # the others' deadlines were not taken by the cut (a full queue to the cut host stalled
    # the router for every link once: all five controllers under the safe hold)
    misses = {}
    for th in (x.data for x in rec.entries if x.topic.endswith("/thrust")):
        for c in th["deadline_miss"]:
            misses[c] = misses.get(c, 0) + 1
    assert all(misses.get(c, 0) <= 3 for c in ("surge", "heave", "roll")), misses


def seq_of(msg: dict) -> int:
    return msg["seq"]
