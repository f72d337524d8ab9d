"""Sensors, the state and disturbance estimator, and offset-free control: in process (the
cores) and across processes (launch.py, read back from the recording)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT

from agents.loop import run_loop
from common.control.settings import MPCSettings
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.model.sensors import DEFAULT_SIGMA, KINDS, Sensors, default_suite, load_sensors
from estimator.core import DisturbanceEKF, make_estimator
from plant.core import PlantSimulator

P = RobotParams()


def test_the_default_sensors_noise_is_what_is_set_within_10_percent():
    """2000 samples of a fixed state: each component's spread within 10 % of its sigma,
    its mean within 4 standard errors of the truth; the heading comes wrapped."""
    x = np.array([0.3, -0.2, 0.5, 0.1, -0.05, 3.0 + 2 * math.pi, 0.2, 0.0, -0.1, 0.0, 0.1, 0.3])
    sensors = load_sensors("default", seed=7)
    samples = [sensors.sample(k, x) for k in range(2000)]
    for name, (indices, _, _) in KINDS.items():
        y = np.array([s[name] for s in samples])
        truth = x[list(indices)].copy()
        if 5 in indices:  # the heading: wrapped to (-pi, pi]
            truth[indices.index(5)] = math.remainder(truth[indices.index(5)], 2 * math.pi)
            assert np.all(np.abs(y[:, indices.index(5)]) <= math.pi)
        sigma = DEFAULT_SIGMA[name]
        assert np.all(np.abs(y.std(axis=0) / sigma - 1) < 0.10), (name, y.std(axis=0))
        assert np.all(np.abs(y.mean(axis=0) - truth) < 4 * sigma / math.sqrt(len(y))), name


def test_a_sensors_file_sets_rates_noise_and_bias_and_leaves_sensors_out(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[position]\nrate_hz = 5\nsigma = [0.01, 0.02]\nbias = [0.1, 0.0]\n[depth]\n")
    s = load_sensors(str(f), seed=1)
    assert [x.name for x in s.suite] == ["position", "depth"] and s.measured == (0, 1, 2)
    x = np.zeros(12)
    got = [s.sample(k, x) for k in range(400)]
    assert all(("position" in g) == (k % 2 == 0) for k, g in enumerate(got))  # 5 Hz of 10
    pos = np.array([g["position"] for g in got if "position" in g])
    assert np.allclose(pos.mean(axis=0), [0.1, 0.0], atol=0.005)
    assert np.allclose(pos.std(axis=0), [0.01, 0.02], rtol=0.15)
    assert all("attitude" not in g for g in got)


@pytest.mark.parametrize(
    "text, message",
    [
        ("[sonar]\nsigma = 1\n", "unknown sensor 'sonar'"),
        ("[position]\nsigma = [0.1, 0.2, 0.3]\n", "sigma must be one number or a list of 2"),
        ("[depth]\nsigma = -0.1\n", "sigma must be >= 0"),
        ("[rates]\nrate_hz = 50\n", "rate_hz must be in (0, 10]"),
        ("[velocity]\nnoise = 0.1\n", "unknown key 'noise'"),
        ("[attitude\n", "not valid TOML"),
        ("", "no sensor in it"),
    ],
)
def test_a_bad_sensors_file_is_one_line_and_exit_2(tmp_path, text, message):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as exc:
        load_sensors(str(f))
    assert message in str(exc.value) and "\n" not in str(exc.value)
    proc = subprocess.run(
        [sys.executable, "launch.py", "--sensors", str(f), "--out", str(tmp_path / "run")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[-1], proc.stderr
    assert not (tmp_path / "run").exists()


def test_estimator_none_with_noisy_sensors_is_refused(tmp_path):
    cmd = [sys.executable, "launch.py", "--sensors", "default", "--estimator", "none"]
    proc = subprocess.run(
        cmd + ["--out", str(tmp_path / "r")], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "--estimator none needs --sensors ideal" in proc.stderr


def test_the_filter_error_is_consistent_with_its_covariance():
    """A seeded run of the robot under a varying command and an unknown constant force,
    default sensors: the normalised estimation error squared of pose and velocity averages
    near its dimension (12; a filter that believed itself 2x better than it is would show
    ~48), and the force estimate ends within 3 sigma of the truth."""
    force = np.array([1.5, -0.8, 0.6, 0.0, 0.0, 0.0])
    sim = PlantSimulator(P, INITIAL_STATE, DT, 10)
    sim.disturbance = lambda t: force
    sensors = Sensors(default_suite(), seed=3)
    ekf = DisturbanceEKF(P, DT, 1, sensors.suite)
    ekf.start(sensors.sample(0, sim.x), INITIAL_STATE)
    nees, d_err = [], []
    for k in range(1, 601):
        t = k * DT
        u = np.array(
            [3 * math.sin(0.3 * t), 2 * math.cos(0.2 * t), 0.0, 0.0, 0.5 * math.sin(0.5 * t)]
        )
        res = sim.step(u, t)
        e = ekf.step(res.tau_cmd, sensors.sample(k, sim.x))
        if k >= 100:
            err = e.x - sim.x
            nees.append(float(err @ np.linalg.solve(ekf.P[:12, :12], err)))
            d_err.append((e.d[:3] - force[:3]) / e.sigma[12:15])
    assert 6 < np.mean(nees) < 24, np.mean(nees)
    assert np.all(np.abs(d_err[-1]) < 3), d_err[-1]


@pytest.fixture(scope="module")
def helix20(tmp_path_factory):
    from common.reference.path import load_path
    from common.reference.run import build_run_reference, default_cache_dir

    return build_run_reference(
        P, load_path("helix"), INITIAL_STATE, DT, 20.0, 6, "feasible", str(default_cache_dir())
    )


@pytest.mark.parametrize("controller", ["dmpc", "cmpc"])
def test_a_constant_unknown_force_leaves_no_steady_error_with_the_estimator(
    controller, helix20, tmp_path
):
    """Offset-free: an unknown constant force on the nominal robot (a CSV the controllers
    do not see), perfect sensors. Without the estimator the MPC keeps a steady error
    (measured, 2026-12-21: the mean over the last 5 s DMPC 4.9 mm, CMPC 3.3 mm); with it,
    that mean is 0.27 and 0.16 mm, about a twentieth."""
    csv = tmp_path / "force.csv"
    csv.write_text("t,X,Y,Z,K,M,N\n0,3.0,1.0,2.0,0.1,0,0\n")
    s = MPCSettings()
    errs = {}
    for est in (False, True):
        r = run_loop(controller, P, s, helix20, disturbance=str(csv), estimator=est)
        e = np.linalg.norm(r.x[:, :3] - helix20.eta_ref[: len(r.x), :3], axis=1)
        errs[est] = float(np.mean(e[r.t >= r.t[-1] - 5]))
    assert errs[False] > 0.002, errs  # the force does offset the plain MPC
    # measured 0.27 mm (DMPC) and 0.16 mm (CMPC), 0.054 and 0.050 of the plain MPC's
    assert errs[True] < {"dmpc": 0.0006, "cmpc": 0.0004}[controller], errs
    assert errs[True] < 0.12 * errs[False], errs


def test_a_run_with_sensors_goes_through_the_estimator_and_no_controller_reads_truth(tmp_path):
    """launch.py --sensors default: the plant publishes measurements (not the state), the
    estimator the state with d_hat and its sigma, every step; the estimator and the
    controllers subscribe to neither truth nor thrust (both hold the true disturbance)."""
    import zenoh

    from common.bus.keys import Keys, kind_of
    from common.control.registry import SUBSYSTEM_NAMES
    from common.recording.mcap_io import read_run

    out = tmp_path / "run"
    cmd = [sys.executable, "launch.py", "--sensors", "default", "--seed", "5"]
    cmd += ["--duration", "3", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["config"]["sensors"] == "default" and s["config"]["seed"] == 5
    msgs = read_run(out).messages(valid_only=True)
    by = {}
    for m in msgs:
        by.setdefault(kind_of(m.topic), []).append(m.data)
    # one per step (and copies marked resent, should the plant have waited long)
    assert sorted(m["seq"] for m in by["measurement"] if not m.get("resent")) == list(range(31))
    states = {m["seq"]: m for m in by["state"]}
    truth = {m["seq"]: m for m in by["truth"]}
    assert sorted(states) == list(range(31))
    assert all(
        len(st["d_hat"]) == 6 and len(st["sigma"]) == 24 and len(st["d_rate"]) == 6
        for st in states.values()
    )
    # the default sensors' calm and agile force models: the agile one's chance, each step
    assert all(0 <= st["agile_chance"] <= 1 for st in states.values())
    # an estimate, not the truth: off by about the sensors' noise, not more
    dpos = [np.linalg.norm(np.subtract(states[k]["eta"][:3], truth[k]["eta"][:3])) for k in truth]
    assert 0 < np.median(dpos) < 0.02
    events = by["event"]
    ready = {e["source"]: e["data"]["subscriptions"] for e in events if e["kind"] == "ready"}
    assert set(ready) == {"plant", "recorder", "estimator", "planner", *SUBSYSTEM_NAMES}
    keys = Keys()
    for k in (keys.truth, keys.thrust):
        readers = {
            r
            for r, subs in ready.items()
            if any(zenoh.KeyExpr(x).intersects(zenoh.KeyExpr(k)) for x in subs)
        }
        assert readers <= {"recorder"} | ({"plant"} if k == keys.thrust else set()), (k, readers)
    started = next(e for e in events if e["kind"] == "started")
    assert started["data"]["estimator"] == "ekf" and started["data"]["sensors"] == "default"
    # the summary's errors: from the truth, per window, against the path and the target
    tr = s["tracking"]
    assert tr["path"]["whole"]["max_m"] == pytest.approx(max(dpos_path(truth)), rel=1e-12)
    # the whole run's figures are the truth's; a 3 s run is still joining the path
    assert s["max_position_error_m"] == tr["path"]["whole"]["max_m"] > 0.10
    assert s["joined_s"] is None and tr["path"]["joined"]["rms_m"] is None
    # the helix's target starts off the path (it starts at the robot): warned once
    dev = [e for e in events if e["kind"] == "target_deviation"]
    assert len(dev) == 1 and dev[0]["level"] == "warning"
    assert dev[0]["data"]["max_m"] == pytest.approx(tr["target_vs_path"]["whole"]["max_m"])
    est = s["estimation"]
    assert est == {} or len(est["disturbance_rms"]) == 6  # t >= 10 s only: none in 3 s


def dpos_path(truth: dict) -> list:
    return [np.linalg.norm(np.subtract(d["eta"][:3], d["eta_ref"][:3])) for d in truth.values()]


def test_the_summary_windows_and_the_estimation_error_are_what_the_records_say():
    """tracking and estimation of summary.json on a synthetic record: 30 s, the true
    position 10 cm off the path until t = 10 s and 1 cm after, the target 1 cm off the path
    throughout on the other side, the estimate 3 mm off the truth, d_hat 0.5 N off."""
    from analysis.summary import summarise

    recs = []
    for k in range(301):
        t = k * DT
        off = 0.10 if t < 10 - 1e-9 else 0.01
        truth = {"seq": k, "t": t, "eta": [off, 0, 0, 0, 0, 0], "nu": [0.0] * 6}
        truth.update(eta_ref=[0.0] * 6, nu_ref=[0.0] * 6, disturbance=[1.0, 0, 0, 0, 0, 0])
        state = {"seq": k, "t": t, "eta": [off, 0.003, 0, 0, 0, 0], "nu": [0.0] * 6}
        state.update(final=k == 300, d_hat=[1.5, 0, 0, 0, 0, 0])
        recs += [("dmpc/rov0/truth", 0, 0, truth), ("dmpc/rov0/state", 0, 0, state)]
    path = {"seq": 0, "t": 0.0, "points": [[0, 0, 0]] * 301, "dt": DT}
    path["target_points"] = [[-0.01, 0, 0]] * 301
    recs.insert(0, ("dmpc/rov0/path", 0, 0, path))
    s = summarise(recs, "dmpc", "x")
    tr = s["tracking"]
    # joined at 10 s: from then on within the bound (5 cm)
    assert s["joined_s"] == pytest.approx(10.0) and s["join_bound_m"] == 0.05
    assert tr["path"]["joined"] == pytest.approx({"rms_m": 0.01, "max_m": 0.01, "mean_m": 0.01})
    assert tr["path"]["whole"]["max_m"] == pytest.approx(0.10)
    assert tr["path"]["whole"]["mean_m"] == pytest.approx((100 * 0.10 + 201 * 0.01) / 301)
    assert tr["path"]["last"]["mean_m"] == pytest.approx(0.01)
    assert tr["target"]["joined"]["rms_m"] == pytest.approx(0.02)
    assert tr["target_vs_path"]["whole"] == pytest.approx(
        {"rms_m": 0.01, "max_m": 0.01, "mean_m": 0.01}
    )
    whole = np.sqrt((100 * 0.10**2 + 201 * 0.01**2) / 301)
    assert s["rms_position_error_m"] == pytest.approx(whole)
    assert s["max_position_error_m"] == pytest.approx(0.10)
    assert s["joined_rms_position_error_m"] == pytest.approx(0.01)
    assert s["joined_max_position_error_m"] == pytest.approx(0.01)
    assert s["estimation"]["position_rms_m"] == pytest.approx(0.003)
    assert s["estimation"]["disturbance_rms"] == pytest.approx([0.5, 0, 0, 0, 0, 0])


def test_the_sensors_decide_how_fast_the_force_estimate_follows():
    """Exact sensors allow the fastest force model (with a trend), the default suite a
    slower one, slow positioning the slowest; each choice keeps the sensors' noise in
    d_hat within the budget, and the next faster one would not."""
    from common.model.sensors import fed_sensors
    from estimator.core import AGILITY, NOISE_BUDGET, choose_agility

    slow = load_sensors(str(ROOT / "docs/examples/sensors_slow_positioning.toml"), 0)
    chosen = {}
    for name, suite in [
        ("ideal", fed_sensors("ideal").suite),
        ("default", default_suite()),
        ("slow", slow.suite),
    ]:
        a = choose_agility(P, DT, 1, suite)
        chosen[name] = AGILITY.index(a)
        assert np.all(DisturbanceEKF(P, DT, 1, suite, a).steady_noise() <= NOISE_BUDGET)
        if chosen[name] > 0:
            faster = DisturbanceEKF(P, DT, 1, suite, AGILITY[chosen[name] - 1])
            assert np.any(faster.steady_noise() > NOISE_BUDGET), name
    assert chosen["ideal"] < chosen["default"] < chosen["slow"], chosen


def test_the_estimator_is_calm_at_rest_and_agile_under_a_changing_force(helix20, monkeypatch):
    """Default sensors allow a calm force model, and the fastest one only at more noise:
    the estimator runs both as one multiple-model filter. At rest the calm one's chance
    wins, under the paper's periodic force the agile one's, and the robot (CMPC, nominal,
    20 s) tracks in each case about as well as with the better of the two alone and
    clearly better than with the worse."""
    import estimator.core as ec
    from common.model.sensors import load_sensors as load

    calm = ec.choose_agility(P, DT, 1, default_suite())
    assert calm != ec.AGILITY[0]
    rms, agile_chance = {}, {}
    for dist in ("none", "paper"):
        for model in ("adaptive", "calm", "agile"):
            with monkeypatch.context() as m:
                if model != "adaptive":  # that model alone
                    fixed = [calm if model == "calm" else ec.AGILITY[0]]
                    m.setattr(
                        ec,
                        "make_estimator",
                        lambda p, dt, n, s, a=fixed: ec.AdaptiveEKF(p, dt, n, s, a),
                    )
                r = run_loop(
                    "cmpc", P, MPCSettings(), helix20, disturbance=dist,
                    sensors=load("default", 0), estimator=True,
                )  # fmt: skip
            late = r.t >= 10
            e = np.linalg.norm(r.x[:, :3] - helix20.eta_ref[: len(r.x), :3], axis=1)
            rms[dist, model] = float(np.sqrt(np.mean(e[late] ** 2)))
            if model == "adaptive":
                agile_chance[dist] = float(r.extra["chance"][late, 1].mean())
    print(rms, agile_chance)
    assert agile_chance["none"] < 0.2 and agile_chance["paper"] > 0.8, agile_chance
    for dist in ("none", "paper"):
        best = min(rms[dist, "calm"], rms[dist, "agile"])
        worst = max(rms[dist, "calm"], rms[dist, "agile"])
        assert rms[dist, "adaptive"] < 1.1 * best and rms[dist, "adaptive"] < 0.85 * worst, rms


def test_a_current_is_followed_as_a_turning_force(helix20):
    """A uniform current (it acts through the velocity relative to the oil, and turns with
    the robot in its body frame) on the nominal robot, default sensors: d_hat, with its
    trend, follows it, and the robot tracks to under 2 cm (measured 1.7 cm RMS over
    t >= 10 s of this 20 s run; 2.0 cm with the force estimate alone, no trend, no
    partners)."""
    from common.model.sensors import load_sensors as load

    r = run_loop(
        "dmpc",
        P,
        MPCSettings(),
        helix20,
        disturbance="current:0.05,-0.05,0.02",
        sensors=load("default", 0),
        estimator=True,
    )
    e = np.linalg.norm(r.x[:, :3] - helix20.eta_ref[: len(r.x), :3], axis=1)
    rms = float(np.sqrt(np.mean(e[r.t >= 10] ** 2)))
    print("rms", rms)
    assert rms < 0.02, rms


def test_a_ramp_force_is_followed_with_its_trend(helix20, tmp_path, monkeypatch):
    """A force that grows steadily (0.25 N/s in surge, sway and heave), exact sensors: the
    estimated rate of change finds the slope, and the estimate does not lag the force as a
    constant's estimate does (about slope / bandwidth: 0.12 N at 2 rad/s)."""
    import estimator.core as ec

    csv = tmp_path / "ramp.csv"
    csv.write_text("t,X,Y,Z,K,M,N\n0,0,0,0,0,0,0\n20,5,-5,5,0,0,0\n")
    slope = np.array([0.25, -0.25, 0.25])
    lag = {}
    for agility in (None, (2.0, 0.0)):
        if agility:
            monkeypatch.setattr(ec, "AGILITY", (agility,))
        r = run_loop("cmpc", P, MPCSettings(), helix20, disturbance=str(csv), estimator=True)
        late = r.t >= 10
        lag[agility] = np.abs((r.d_hat[late, :3] - np.outer(r.t[late], slope)).mean(axis=0))
        if agility is None:
            assert np.allclose(r.d_rate[late, :3].mean(axis=0), slope, rtol=0.1), r.d_rate
    assert np.all(lag[None] < 0.05), lag
    assert np.all(lag[(2.0, 0.0)] > 0.08), lag


#: the phase of the paper's force the suite flies (rad): of bench.partners' four, the one
#: that separates the two most (phase 3.0 turns on the machine's rounding)
PARTNERS_PHASE = 4.5


def test_partners_meet_a_sway_force_that_one_input_agents_do_not(tmp_path):
    """The paper's periodic force (5 N at 1 rad/s in surge, sway and heave; a third of it
    in sway, which no thruster pushes) from phase 4.5, on the nominal robot, exact sensors,
    estimator on, 20 s, the agents' rounds mixed as they were by default (``--combine
    mixing --rounds 3 --attitude-smooth 0``): agents that
    optimise their input with a partner's (yaw with surge, roll with heave) track far
    better than agents that optimise their own input alone against their peers' fixed
    plans, and do not roll over (a roll-over, an infinite RMS, fails). One phase of
    ``python -m bench.partners``, the study over four phases (median RMS over t >= 10 s
    0.99 against 3.1 cm, 2026-12-21). With the rounds combined (the default) every
    agent's move is weighed with its peers', and alone the agents tracked as well as with
    partners (0.565 against 0.598 cm here, 2026-12-24); mixed, with five rounds and the
    kink rounded, 0.87 against 0.70 cm."""
    from bench import partners

    old = {"combine": "mixing", "rounds": 3, "attitude_smooth": 0.0}
    rms = partners.measure(PARTNERS_PHASE, tmp_path, partners.reference(20.0), 20.0, **old)
    print(rms)
    # measured at this phase over 20 s (2026-12-21): partners 0.889 cm, alone 5.09 cm
    # (0.17 of it)
    assert np.isfinite(rms[1]) and rms[1] < 0.02, rms
    assert rms[1] < 0.5 * rms[0], rms


def test_the_final_measurement_is_answered_when_the_end_of_the_run_comes_first():
    """The plant's end event and its final measurement travel on different keys and may
    arrive in either order: with the end already in, the estimator still answers the final
    measurement (the recording's final state), then stops."""
    import threading

    from common.bus.transport import Inbox
    from common.model.sensors import fed_sensors
    from estimator.process import Estimation

    class Node:  # what Estimation uses of a node: a key and a send
        class keys:
            state = "dmpc/test/state"

        def __init__(self):
            self.sent = []

        def send(self, key, msg):
            self.sent.append(msg)
            return msg.__dict__ if hasattr(msg, "__dict__") else msg

    suite = fed_sensors("ideal")
    inbox, node, ended = Inbox(), Node(), threading.Event()
    ekf = make_estimator(P, DT, 1, suite.suite)

    def measurement(k, final):
        m = {"seq": k, "t": k * DT, "final": final, "tau_cmd": [0.0] * 6}
        m.update({n: list(v) for n, v in suite.sample(k, INITIAL_STATE).items()})
        return m

    inbox.put(("measurement", 0), measurement(0, False))
    ended.set()  # the end first ...
    late = threading.Timer(0.2, lambda: inbox.put(("measurement", 1), measurement(1, True)))
    late.start()  # ... the final measurement after it
    Estimation(node, inbox, ekf, [], ended).run()
    late.join()
    assert [m.seq for m in node.sent] == [0, 1] and node.sent[-1].final
