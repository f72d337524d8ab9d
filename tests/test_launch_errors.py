"""launch.py's failures end in one line and a non-zero exit, never a traceback, with no
process left: certificates checked before anything starts (a router certificate that does
not name the --listen host, another CA's certificate, an expired one), a recorder that
cannot connect at run time, a role that was never started, Ctrl-C during the start."""

from __future__ import annotations

import datetime as dt
import shutil
import signal
import subprocess
import sys
import time

import pytest
from e2e import ROOT, command_lines, free_port, launch_cmd, wait_for

from common.config import RunConfig
from common.security.certs import write_certs
from common.security.tls import Secure, router_hosts

#: a loopback address the certificates of ``launch.py certs`` do not name (localhost and
#: 127.0.0.1 always): TLS to it is refused as to a host the certificate lacks
OTHER_HOST = "127.0.0.2"


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """Certificates for a router reached at 10.9.9.9 (and localhost, 127.0.0.1)."""
    d = tmp_path_factory.mktemp("certs")
    write_certs(d, ["rov0"], hosts=["10.9.9.9"])
    return d


def left_behind(*needles: str, timeout: float = 10.0) -> list[str]:
    """Live processes whose command line holds any of ``needles``, once none is (or after
    ``timeout`` s, those still there)."""

    def left():
        return [f"{pid} {c}" for pid, c in command_lines().items() if any(n in c for n in needles)]

    wait_for(lambda: not left(), timeout, every=0.1)
    return left()


def secure_launch(out, host: str, port: int, certs, *args) -> list:
    cmd = launch_cmd(out, port, "--secure", str(certs), *args)
    cmd[cmd.index("--listen") + 1] = f"tls/{host}:{port}"
    return cmd


def one_line_error(p: subprocess.CompletedProcess, code: int) -> str:
    assert p.returncode == code, p.stderr[-3000:]
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_a_router_certificate_without_the_listen_host_is_one_line_and_nothing_starts(
    tmp_path, certs
):
    """--listen tls/127.0.0.2:PORT with a router certificate for 10.9.9.9 (the user's
    case: it used to start, the recorder was refused with BadCertificate, and launch.py
    died in a KeyError): one line naming the certificate, the host and the command that
    fixes it, exit code 2, no run directory, no process."""
    out, port = tmp_path / "run", free_port()
    p = subprocess.run(
        secure_launch(out, OTHER_HOST, port, certs),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    line = one_line_error(p, 2)
    assert str(certs / "router.pem") in line and f"does not name {OTHER_HOST}" in line, line
    assert f"launch.py certs --out {certs} --host 10.9.9.9 --host {OTHER_HOST}" in line, line
    assert not out.exists()
    assert left_behind(str(out), f"{OTHER_HOST}:{port}") == []
    # the command it names fixes it (the CA kept): the check then passes
    fixed = tmp_path / "fixed"
    shutil.copytree(certs, fixed)
    write_certs(fixed, ["rov0"], hosts=["10.9.9.9", OTHER_HOST])
    Secure(str(fixed), "router").check(router_hosts([f"tls/{OTHER_HOST}:{port}"]))
    # a fleet's router checks its own the same way
    r = subprocess.run(
        [sys.executable, str(ROOT / "launch.py"), "router", "--secure", str(certs),
         "--listen", f"tls/{OTHER_HOST}:{port}"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert f"does not name {OTHER_HOST}" in one_line_error(r, 2)
    assert left_behind(f"{OTHER_HOST}:{port}") == []


def test_another_cas_certificate_is_one_line_before_anything_starts(tmp_path, certs):
    d, other = tmp_path / "c", tmp_path / "other"
    shutil.copytree(certs, d)
    write_certs(other, ["rov0"])
    for suffix in (".pem", ".key"):
        shutil.copy(other / f"yaw{suffix}", d / f"yaw{suffix}")
    out, port = tmp_path / "run", free_port()
    p = subprocess.run(
        secure_launch(out, "127.0.0.1", port, d),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    line = one_line_error(p, 2)
    assert f"{d / 'yaw.pem'} is not signed by the CA {d / 'ca.pem'}" in line, line
    assert not out.exists() and left_behind(str(out), f"127.0.0.1:{port}") == []


def test_what_tls_would_refuse_of_a_certificate_is_one_line(tmp_path, certs):
    """Expired, not yet valid, another role's, a key of another certificate, not PEM: each
    a one-line ValueError naming the file; the router's names its hosts (IP or DNS)."""
    now = dt.datetime.now(dt.UTC)
    yaw = Secure(str(certs), "yaw")
    yaw.check()
    with pytest.raises(ValueError, match=r"yaw\.pem expired on .*--host HOST"):
        yaw.check(now=now + dt.timedelta(days=366))
    with pytest.raises(ValueError, match=r"ca\.pem is not valid before .*clock"):
        yaw.check(now=now - dt.timedelta(days=1))
    d = tmp_path / "c"
    shutil.copytree(certs, d)
    shutil.copy(d / "yaw.pem", d / "surge.pem")
    with pytest.raises(ValueError, match=r"surge\.pem is the certificate of yaw\.rov0\.dmpc"):
        Secure(str(d), "surge").check()
    shutil.copy(d / "yaw.key", d / "heave.key")
    with pytest.raises(ValueError, match=r"heave\.key is not the key of .*heave\.pem"):
        Secure(str(d), "heave").check()
    (d / "roll.pem").write_text("not a certificate\n")
    with pytest.raises(ValueError, match=r"roll\.pem is not a PEM certificate"):
        Secure(str(d), "roll").check()
    router = Secure(str(certs), "router")
    router.check(["127.0.0.1", "localhost", "10.9.9.9"])
    with pytest.raises(ValueError, match="does not name robot.local") as exc:
        router.check(["10.9.9.9", "robot.local"])
    assert "\n" not in str(exc.value)
    eps = ["tls/0.0.0.0:7447", "tls/[::]:7448", "tls/10.9.9.9:7449?iface=eth0", "tls/[::1]:1"]
    assert router_hosts(eps, "tls/127.0.0.1:7447") == ["10.9.9.9", "::1", "127.0.0.1"]


#: launch.py's run without its checks before the start (``LaunchConfig.validate``): what a
#: certificate that changed after them, or a router that refuses, does at run time
UNCHECKED = """
from common import config
from common.process.lifecycle import run_entry_point
from supervisor import cli
from supervisor.run import LaunchConfig, run

def configure(args):
    return LaunchConfig(config.from_args(args), tuple(args.listen), (), None, "router")

run_entry_point("launch.py", cli.run_parser(), run, configure)
"""


def test_a_recorder_that_cannot_connect_ends_the_run_in_one_line(tmp_path, certs):
    """The run of the user's case past the checks: the recorder is refused (BadCertificate)
    and exits before it is ready. launch.py names it, with its last line, starts nothing
    else, exits 1 with no traceback and leaves no process (it used to die in
    ``KeyError: 'plant'``, waiting for a plant it had never started)."""
    out, port = tmp_path / "run", free_port()
    cmd = secure_launch(out, OTHER_HOST, port, certs)
    cmd[1:2] = ["-c", UNCHECKED]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 1, p.stderr[-3000:]
    assert "Traceback" not in p.stderr and "KeyError" not in p.stderr, p.stderr[-3000:]
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("launch.py: error: recorder exited with code 2 before it was ready")
    assert "no other process was started" in last and "cannot open Zenoh session" in last
    assert not (out / "logs" / "plant.log").exists()
    assert left_behind(str(out), f"{OTHER_HOST}:{port}") == []


def test_waiting_for_a_role_never_started_is_no_keyerror(tmp_path, monkeypatch):
    """The supervisor's lookups of a role it never started (the plant, when the recorder
    failed first) answer instead of raising; the watch ends the run naming the one that
    failed, with its last line, and never starts the plant."""
    from common.bus.transport import make_config
    from common.process import priority
    from common.process.lifecycle import Stop, node_process
    from supervisor.procs import ProcSpec, StartError, Supervisor
    from supervisor.run import Watch, start_and_watch

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)  # (a peer sets it: not for later tests)
    (tmp_path / "logs").mkdir()
    sup = Supervisor(tmp_path, priority.plan_tiers(None, False, False))
    t0 = time.monotonic()
    assert sup.wait("plant", 0.2) is None and time.monotonic() - t0 >= 0.15  # no spin
    assert not sup.started("plant") and sup.tail("plant") == ""
    sup.kill("plant")
    sup.stop(["plant"])
    with pytest.raises(StartError, match=r"^yaw could not be started: .*/nonexistent"):
        sup.start(ProcSpec("yaw", ["/nonexistent/python"]))
    assert "yaw" not in sup.procs
    failing = [sys.executable, "-c", "import sys; print('refused: BadCertificate'); sys.exit(2)"]
    specs = [
        ProcSpec("recorder", failing, restartable=True, tier="record"),
        ProcSpec("plant", [sys.executable, "-c", "raise SystemExit('must not start')"]),
    ]
    cfg = RunConfig(quiet=True, startup_timeout=60.0)
    with node_process("launch", "rov0", make_config(mode="peer")) as (node, _):
        watch = Watch(cfg, node, sup, tmp_path)
        start_and_watch(watch, sup, specs, Stop(), time.monotonic())
        assert watch.error == (
            "recorder exited with code 2 before it was ready (no other process was "
            "started): refused: BadCertificate"
        )
        assert not sup.started("plant")
        bare = Watch(cfg, node, Supervisor(tmp_path, sup.tiers), tmp_path)
        bare.until_end(Stop())  # (the guard: a plant never started is named, not awaited)
        assert bare.error == "plant was never started"
        watch.intake.close()
        bare.intake.close()


def test_ctrl_c_while_the_run_starts_stops_every_process(tmp_path):
    """SIGINT as soon as launch.py has started the recorder: exit 130 with its one line,
    no traceback, nothing left."""
    out, port = tmp_path / "run", free_port()
    err_path = tmp_path / "launch.err"
    with open(err_path, "w") as err:
        p = subprocess.Popen(
            launch_cmd(out, port), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, text=True
        )
    try:
        assert wait_for(lambda: (out / "logs" / "recorder.log").exists(), 120), (
            err_path.read_text()[-3000:]
        )
        p.send_signal(signal.SIGINT)
        assert p.wait(120) == 130, err_path.read_text()[-3000:]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    err = err_path.read_text()
    assert "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == "launch.py: interrupted; every process stopped"
    assert left_behind(str(out), f"127.0.0.1:{port}") == []


def test_every_process_runs_launch_pys_code_whatever_the_current_directory_holds(tmp_path):
    """A user who starts a run from inside another checkout (its plant/, agents/ ... beside
    them) still runs launch.py's own code in every process: the children do not put the
    current directory first on their path. Here the directory's plant and agents packages
    would fail the run at once."""
    for pkg in ("plant", "agents"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
        (tmp_path / pkg / "__main__.py").write_text("raise SystemExit('the decoy ran')\n")
    out = tmp_path / "run"
    p = subprocess.run(launch_cmd(out, free_port(), "--duration", "2"), cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0 and "decoy" not in p.stderr, p.stderr[-2000:]
    assert (out / "summary.json").exists()
