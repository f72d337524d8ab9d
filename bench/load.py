"""The realtime loop on a slow, busy machine: realtime runs beside CPU hogs, with and
without the scheduling tiers and the publishers' budgets, measured side by side.

    python -m bench.load [--hogs 1] [--cores N] [--duration 30] [--out DIR] [--only NAME ...]

Each case is a ``launch.py --clock realtime`` run (DMPC, the helix, ideal model and
perfect state, no disturbance) beside ``--hogs`` busy loops at nice 0 (other work on the
robot's computer):

* ``idle``: no hog, the reference;
* ``idle, nice`` / ``hog, nice``: the control tier niced (``--rt-priority 0``) instead of
  SCHED_FIFO, the default of a wall-clock run where permitted;
* ``hog`` / ``hog, priorities off``: the tiers against everything at one priority;
* ``kill`` / ``kill, priorities off``: heave SIGKILLed 10 s in and restarted by launch.py
  (its warm-up, below the running controllers or beside them);
* ``flood`` / ``flood, admission off``: 12 s of heavy garbage from one publisher
  (``bench.fuzz --heavy-rate 120``: 200 KB of valid JSON each, 24 MB/s) against the
  receivers' caps by key and per-publisher budgets (``common.bus.admission``), or neither
  (``DMPC_ADMISSION=off``: each type's own cap only).

For each: deadline misses (in all, and of the worst controller), the controllers under the
safe hold, RMS position error over the whole run, step latency, clock slips, and the ratio of
misses to the case it is compared with. The CPU-speed reference (``bench.cpu``) is printed
on top. Writes ``DIR/load.json``; about 40 s a case.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from bench.cpu import describe_reference, speed_reference
from bench.hog import start_hogs, stop_hogs
from bench.record import stamp
from common.bus.keys import kind_of
from common.bus.transport import free_port
from common.control import registry
from common.process.cli import Parser, int_in, positive_float

ROOT = Path(__file__).resolve().parents[1]
#: the flood of heavy valid messages (24 MB/s) this benchmark and the test suite send
FLOOD = [
    "--duration",
    "12",
    "--seed",
    "2",
    "--rate",
    "0",
    "--large-rate",
    "0",
    "--heavy-rate",
    "120",
    "--heavy-bytes",
    "200000",
]
#: name -> (hogs used, launch.py flags, extra environment, action once ready, compared with)
CASES = {
    "idle": (False, [], {}, None, None),
    "idle, nice": (False, ["--rt-priority", "0"], {}, None, "idle"),
    "hog": (True, [], {}, None, "idle"),
    "hog, nice": (True, ["--rt-priority", "0"], {}, None, "hog"),
    "hog, priorities off": (True, ["--priorities", "off"], {}, None, "hog"),
    "kill": (True, [], {}, "kill", "hog"),
    "kill, priorities off": (True, ["--priorities", "off"], {}, "kill", "kill"),
    "flood": (True, [], {}, "flood", "hog"),
    "flood, admission off": (True, [], {"DMPC_ADMISSION": "off"}, "flood", "flood"),
}


def build_parser() -> Parser:
    ap = Parser(
        prog="bench.load",
        description=(
            "Realtime runs beside CPU hogs, with and without the scheduling tiers and the "
            "publishers' budgets, side by side."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--hogs", type=int_in(0, 16), default=1, help="busy-loop processes beside the loaded cases"
    )
    ap.add_argument(
        "--duration",
        type=positive_float,
        default=30.0,
        help="simulated (= wall) time of each run, s",
    )
    ap.add_argument(
        "--out", default=str(ROOT / "runs" / "load"), help="directory of the runs and load.json"
    )
    ap.add_argument(
        "--cores",
        type=int_in(1, 1024),
        default=None,
        help=(
            "pin this benchmark, its runs and its hogs to the first CORES CPUs "
            "(a smaller machine); default: all"
        ),
    )
    ap.add_argument(
        "--only",
        nargs="+",
        choices=sorted(CASES),
        metavar="CASE",
        help=f"run only these cases: {', '.join(CASES)}",
    )
    return ap


def progress(text: str) -> None:
    print(f"[bench.load] {text}", file=sys.stderr, flush=True)


def pid_of(port: int, role: str) -> int | None:
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if f"tcp/127.0.0.1:{port}" in cmd and f" -m agents {role} " in cmd:
                return int(d.name)
    return None


def _fresh_run_dir(out: Path, name: str) -> Path:
    """The case's run directory under out (its name without commas or spaces), emptied of an
    earlier run."""
    run_dir = out / name.replace(", ", "-").replace(" ", "-")
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    return run_dir


def _launch_cmd(duration: float, run_dir: Path, port: int, flags: list[str]) -> list[str]:
    """The case's ``launch.py --clock realtime`` command, listening on port for bench.fuzz."""
    return [
        sys.executable,
        str(ROOT / "launch.py"),
        "--clock",
        "realtime",
        "--duration",
        str(duration),
        "--out",
        str(run_dir),
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--quiet",
        *flags,
    ]


def _wait_ready(p: subprocess.Popen, err_path: Path, t0: float) -> None:
    """Until launch.py reports its processes ready on stderr, exits, or 300 s after t0."""
    while (
        "processes ready" not in err_path.read_text()
        and p.poll() is None
        and time.monotonic() - t0 < 300
    ):
        time.sleep(0.1)


def _act(action: str | None, port: int, env: dict) -> None:
    """The case's action once the run is ready: SIGKILL heave 10 s in, or 12 s of flood from
    bench.fuzz 2 s in (returning when the flood ends), or nothing."""
    if action == "kill":
        time.sleep(10.0)
        pid = pid_of(port, registry.SUBSYSTEM_NAMES[1])  # heave
        if pid:
            os.kill(pid, signal.SIGKILL)
    elif action == "flood":
        time.sleep(2.0)
        subprocess.run(
            [sys.executable, "-m", "bench.fuzz", "--connect", f"tcp/127.0.0.1:{port}", *FLOOD],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=120,
        )


def run_case(name: str, hogs: int, duration: float, out: Path) -> dict:
    """Run one case of CASES beside its hogs and measure it."""
    use_hogs, flags, env_extra, action, _ = CASES[name]
    run_dir = _fresh_run_dir(out, name)
    port = free_port()
    env = dict(os.environ, **env_extra)
    cmd = _launch_cmd(duration, run_dir, port, flags)
    hog_procs = start_hogs(hogs if use_hogs else 0)
    err_path = out / f"{run_dir.name}.err"
    t0 = time.monotonic()
    try:
        with open(err_path, "w") as err:
            p = subprocess.Popen(
                cmd,
                cwd=ROOT,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=err,
                start_new_session=True,
            )
            try:
                _wait_ready(p, err_path, t0)
                _act(action, port, env)
                p.wait(duration + 300)
            finally:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGINT)
                    p.wait(30)
    finally:
        stop_hogs(hog_procs)
    return measure(name, run_dir, p.returncode, err_path)


def measure(name: str, run_dir: Path, code: int, err_path: Path) -> dict:
    """The figures of one case from its summary and recording."""
    from common.recording.mcap_io import read_run

    row = {"case": name, "exit": code}
    if not (run_dir / "summary.json").exists():
        lines = err_path.read_text().strip().splitlines()
        row["error"] = lines[-1] if lines else f"exit {code}"
        return row
    s = json.loads((run_dir / "summary.json").read_text())
    msgs = read_run(run_dir).messages(valid_only=True)
    per = Counter()
    for m in msgs:
        if kind_of(m.topic) == "thrust":
            per.update(m.data["deadline_miss"].keys())
    events = [m.data for m in msgs if kind_of(m.topic) == "event"]
    back = [e["text"].rsplit("back after ", 1)[-1] for e in events if e["kind"] == "restart"]
    row.update(
        completed=s["completed"],
        steps=s["steps"],
        rms_cm=None if s["rms_position_error_m"] is None else s["rms_position_error_m"] * 100,
        misses=s["deadline_misses"],
        worst=max(per.items(), key=lambda kv: kv[1]) if per else None,
        safe_hold=s.get("safe_hold_steps", {}),
        latency_p50=s["step_latency_ms"]["p50"],
        latency_p99=s["step_latency_ms"]["p99"],
        clock_slips=sum(1 for e in events if e["kind"] == "clock_slip"),
        restart_back=back,
        rate_limited=sum(
            p["by_reason"].get("rate_limited", 0)
            for p in s["rejected_messages"].get("by_process", {}).values()
        ),
        priorities=s.get("priorities", {}).get("tiers", {}).get("control")
        if s.get("priorities", {}).get("enabled")
        else "off",
        error=s.get("error"),
    )
    return row


def table(rows: list[dict], hogs: int) -> str:
    by = {r["case"]: r for r in rows}
    lines = [
        "| case | misses | worst controller | ratio | safe hold | RMS (whole run) "
        "| step latency p50 / p99 | clock slips | notes |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "misses" not in r:
            lines.append(f"| {r['case']} | - | - | - | - | - | - | - | failed: {r.get('error')} |")
            continue
        base = by.get(CASES[r["case"]][4] or "")
        ratio = (
            f"{(r['misses'] + 1) / (base['misses'] + 1):.1f}x {base['case']}"
            if base and "misses" in base
            else ""
        )
        worst = f"{r['worst'][0]} {r['worst'][1]}" if r["worst"] else "-"
        hold = ", ".join(f"{c} {n}" for c, n in r["safe_hold"].items()) or "none"
        notes = []
        if r["restart_back"]:
            notes.append(f"restarted, back after {', '.join(r['restart_back'])}")
        if r["rate_limited"]:
            notes.append(f"{r['rate_limited']} rate-limited")
        if not r["completed"]:
            notes.append(f"failed: {r.get('error')}")
        rms = "-" if r["rms_cm"] is None else f"{r['rms_cm']:.2f} cm"
        lines.append(
            f"| {r['case']} | {r['misses']} | {worst} | {ratio} | {hold} | {rms} "
            f"| {r['latency_p50']:.1f} / {r['latency_p99']:.1f} ms | {r['clock_slips']} "
            f"| {'; '.join(notes)} |"
        )
    lines.append("")
    lines.append(
        "ratio: (misses + 1) against the case named; loaded cases beside "
        f"{hogs} CPU hog(s) at nice 0; DMPC, helix, ideal model and perfect state, "
        "no disturbance, --clock realtime"
    )
    return "\n".join(lines)


def headline(rows: list[dict]) -> dict:
    """Each case's figures the docs quote, by case."""
    keys = ("misses", "worst", "restart_back", "rms_cm", "latency_p50", "latency_p99")
    return {r["case"]: {k: r.get(k) for k in keys} | {"exit": r["exit"]} for r in rows}


def main(argv=None) -> int:
    cfg = build_parser().parse_args(argv)
    if cfg.cores:  # inherited by every process started from here
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: cfg.cores])
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    names = cfg.only or list(CASES)
    progress("CPU-speed reference")
    ref = speed_reference()
    rows = []
    t0 = time.monotonic()
    try:
        for i, name in enumerate(names, 1):
            progress(f"{i}/{len(names)} {name} ({time.monotonic() - t0:.0f} s)")
            rows.append(run_case(name, cfg.hogs, cfg.duration, out))
    except KeyboardInterrupt:
        return 130
    text = (
        f"**Measured:** {time.strftime('%Y-%m-%d %H:%M %Z')}, "
        f"{len(os.sched_getaffinity(0))} of {os.cpu_count()} cores\n"
        f"{describe_reference(ref)}\n\n" + table(rows, cfg.hogs)
    )
    print(text, flush=True)
    cores = f"{len(os.sched_getaffinity(0))} of {os.cpu_count()} cores"
    conditions = (
        f"--clock realtime, {cfg.duration:g} s a case; loaded cases beside {cfg.hogs} CPU "
        f"hog(s) at nice 0; {cores}; DMPC, helix, ideal model and perfect state, no "
        "disturbance"
    )
    (out / "load.json").write_text(
        json.dumps(
            {
                **stamp("load", argv, conditions, headline(rows), ref),
                "reference": ref,
                "hogs": cfg.hogs,
                "duration_s": cfg.duration,
                "rows": rows,
                "table": text,
            },
            indent=2,
        )
        + "\n"
    )
    return 0 if all(r.get("exit") == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
