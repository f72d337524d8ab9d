"""bench.speed end to end (``python -m bench.speed --smoke``: every part once, as short
as it runs):
the table, the JSON and the plots are written, and the figures are sane. Structure and
sanity only, never speed."""

import importlib.util
import json
import subprocess
import sys

import pytest
from e2e import ROOT, command_lines

from bench import floor, speed
from common.control.settings import MPCSettings

SUBSYSTEMS = ("surge", "heave", "roll", "pitch", "yaw")


def positive(stats: dict) -> bool:
    return stats["n"] > 0 and 0 < stats["p50"] <= stats["p99"] <= stats["max"]


def test_speed_benchmark_smoke_run_writes_table_json_and_plots(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.speed", "--smoke", "--out", str(out)],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((out / "speed.json").read_text())

    # one Markdown table with the machine on top, printed and stored alike
    assert report["table"] in proc.stdout
    assert proc.stdout.count("| # | benchmark |") == 1
    assert report["table"].startswith("**Measured:**") and "**Machine:**" in report["table"]
    # the CPU-speed reference beside the figures, so a reader can scale them
    ref = report["results"]["reference"]
    assert 0 < ref["solve_ms"] < 100 and 0 < ref["python_ms"] < 1000
    assert f"{ref['solve_ms']:.3f} ms" in report["table"].split("| # |")[0]
    for key in ("cpu", "cores", "python", "casadi"):
        assert report["machine"][key]
    assert report["mode"] == "quick"
    # a progress line per phase on stderr
    for part in range(1, 9):
        assert f"{part}/8" in proc.stderr

    res = report["results"]
    # 1: both solvers on the same problems, and they agree
    assert set(res["solvers"]) == set(SUBSYSTEMS)
    for c in res["solvers"].values():
        assert c["n"] > 0 and positive(c["fast_ms"]) and positive(c["ipopt_ms"])
        assert c["ratio_p50"] > 0
        assert c["max_abs_du_of_bound"] < 1e-2
        assert abs(c["max_cost_gap"]) < 1e-3 * (1 + c["median_cost"])
    # IPOPT with compiled functions (quick: the first subsystem): the same solutions as
    # interpreted IPOPT, both ratios in the table
    first = SUBSYSTEMS[0]
    cc = res["solvers"][first]["ipopt_compiled"]
    assert cc["n"] == res["solvers"][first]["n"] and cc["ratio_p50"] > 0
    assert cc["max_abs_du_of_bound"] < 1e-2
    assert f"| 1 | solver, same problems | {first}: IPOPT, compiled C |" in report["table"]
    assert f"| 1 | solver, same problems | {first}: IPOPT, interpreted (SX) |" in report["table"]
    # 2 and 4: in process vs across processes, the hops
    t = res["transport"]
    assert (
        positive(t["in_process_controllers_ms"])
        and positive(t["zenoh_step_latency_ms"])
        and t["ratio_p50"] > 0
    )
    assert t["in_process_controllers_ms"]["p50"] <= t["in_process_wall_ms"]["p50"]
    assert res["launch"]["exit"] == 0 and res["launch"]["completed"]
    assert positive(res["launch"]["plan_hop_ms"]) and positive(res["launch"]["state_hop_ms"])
    # 3: DMPC vs CMPC, with the paper's figures beside
    c = res["cmpc"]
    assert positive(c["dmpc_solve_sum_ms"]) and {"sqp_sx", "ipopt"} <= set(c["cmpc"])
    for v in c["cmpc"].values():
        assert positive(v["ms"]) and v["ratio_solve_sum"] > 0
    assert abs(c["paper"]["ratio"] - 0.0348 / 0.3729) < 1e-9
    assert c["max_abs_du_sqp_vs_ipopt"] < 0.1
    # 5 and 6: the sweeps (JSON keys are strings)
    assert len(res["horizon"]) >= 2
    for h in res["horizon"].values():
        assert h["steps"] > 0 and positive(h["controllers_ms"])
    assert len(res["rounds"]) >= 2
    for K, r in res["rounds"].items():
        assert r["steps"] and positive(r["step_latency_ms"])
        assert r["rounds_used"] == {K: r["steps"]}  # --round-tol 0: every round, every step
        assert r["deliveries_per_step"]["total"] > 0
    # rounds that stop when the plans agree: fewer rounds, fewer deliveries than every round
    K = str(MPCSettings().rounds)
    every, early = res["rounds"][K], res["early_stop"]
    assert sum(early["rounds_used"].values()) == early["steps"]
    assert early["rounds_used"] != {K: early["steps"]}
    assert early["deliveries_per_step"]["total"] < every["deliveries_per_step"]["total"]
    assert "| 7 | deliveries and CPU per step | early stop / every round |" in report["table"]
    # ... measured in pairs of runs back to back, each run's figures kept
    pairs = early["pairs"]
    assert len(pairs["every"]) == len(pairs["early"]) == report["config"]["stop_pairs"]
    for r in pairs["every"] + pairs["early"]:
        assert r["exit"] == 0 and r["deliveries_per_step"] > 0 and r["cpu_ms_per_step"] > 0
    assert all(r["rounds_used"] == {K: every["steps"]} for r in pairs["every"])
    assert speed.pair_means(early)["ratio"]["deliveries"] < 1
    # a step's phases from the recordings: in order, the last one the summary's step latency
    for x in (every, early):
        ph = x["phases_ms"]
        p50 = [ph[k]["p50"] for k in ("agents_have_state", "round0_sent", "finals_sent")]
        p50.append(ph["plant_has_plans"]["p50"])
        assert 0 < p50[0] <= p50[1] <= p50[2] <= p50[3], ph
        assert ph["plant_has_plans"]["n"] >= x["steps"] - 2
        assert p50[3] == pytest.approx(x["step_latency_ms"]["p50"], rel=0.1)
    assert (
        f"a step's phases (K = {K}, --round-tol 0) | the last agent has the state |"
        in (report["table"])
    )
    # the step latency with the estimator in the loop (the controllers plan on its state)
    est = res["estimator"]
    assert est["exit"] == 0 and positive(est["step_latency_ms"])
    assert est["cpu"]["ms_per_step"]["estimator"] > 0
    assert "| 7 | step latency, estimator in the loop |" in report["table"]
    # 7: where the CPU goes: every process of the run sampled, Zenoh's cost per message
    cpu = res["launch"]["cpu"]
    assert {"plant", "recorder", "launch", *SUBSYSTEMS} <= set(cpu["ms_per_step"])
    assert all(v > 0 for v in cpu["ms_per_step"].values())
    assert abs(cpu["total_ms_per_step"] - sum(cpu["ms_per_step"].values())) < 1e-9
    assert cpu["steps"] > 0 and cpu["wall_ms_per_step"] > 0
    m = res["cpu"]["message_cost"]
    assert m["received"] == m["messages"]
    assert m["publisher_us"] > 0 and m["router_us"] > 0 and m["subscriber_us"] > 0
    assert m["subscriber_in_order_us"] > 0
    assert "| 7 | Zenoh CPU per message | router |" in report["table"]
    # 8: the floor, a step's messages with no work: every row ran all its steps, and the
    # launch run is read against the last row
    fl = res["floor"]
    assert fl["solve_us"] > 0 and len(fl["rows"]) == len(floor.ROWS)
    for r in fl["rows"]:
        assert r["steps"] == report["config"]["floor_steps"] - floor.WARMUP_STEPS
        assert 0 < r["p50_ms"] <= r["p99_ms"] and r["cpu_total_ms_per_step"] > 0
        assert all(v > 0 for v in r["cpu_ms_per_step"].values()), r
    k1, default = fl["rows"][0], fl["rows"][1]
    assert k1["rounds"] == 0 and default["rounds"] == 1 and fl["rows"][-1]["recorder"]
    assert [r["plant_takes"] for r in fl["rows"]].count("round") == 1
    # (that an exchange round costs more than none is the benchmark's figure, not a test's:
    # 30 steps beside a CPU hog measured K = 1 at 62 ms p50 against 44 ms with a round)
    assert "| 8 | the floor: a step's messages, no work (bench.floor) |" in report["table"]
    assert "launch run/floor" in report["table"]
    # the launch runs it made are where it says, and none of their processes is left
    assert (out / "launch" / "summary.json").is_file()
    assert [c for c in command_lines().values() if str(out) in c or "bench.floor" in c] == []

    if importlib.util.find_spec("matplotlib") is None:  # the bench then writes no plots
        assert report["plots"] == []
        return
    assert {p.rsplit("/", 1)[-1] for p in report["plots"]} == {
        "solvers.png",
        "horizon.png",
        "rounds.png",
    }
    for p in report["plots"]:
        with open(p, "rb") as fh:
            data = fh.read()
        assert data.startswith(b"\x89PNG") and len(data) > 1000


def test_floor_benchmark_rejects_bad_input_in_one_line():
    for argv in (["--steps", "5"], ["--solve-us", "-1"], ["--steps", "x"]):
        proc = subprocess.run(
            [sys.executable, "-m", "bench.floor", *argv],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 2, (argv, proc.stderr)
        assert "Traceback" not in proc.stderr and proc.stderr.strip().splitlines()[-1].startswith(
            "python -m bench.floor: error:"
        ), proc.stderr


def test_links_benchmark_measures_every_case_side_by_side(tmp_path):
    """python -m bench.links (few round trips): loopback TCP and TLS, and, as root, across
    network namespaces; every round trip came back, each row has its ratio to loopback."""
    import os

    out = tmp_path / "links"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.links", "--messages", "60", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((out / "links.json").read_text())["rows"]
    want = {"loopback tcp", "loopback tls"}
    if os.geteuid() == 0:
        want |= {"namespaces tcp", "namespaces tls"}
    assert set(rows) == want, rows
    for name, r in rows.items():
        assert r["n"] == 60 and r["lost"] == 0, (name, r)
        assert 0 < r["p50_ms"] <= r["p99_ms"] < 1000  # sanity only
        assert name in proc.stdout
