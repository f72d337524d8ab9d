"""A mission of any length: how long start-up takes and whether memory grows.

    python -m bench.mission [--duration 3600] [--minutes 2] [--out DIR]

Starts ``launch.py --duration DURATION`` (DMPC, the helix, lockstep, ideal model and
perfect state), measures the time from launch to "all processes ready" and to step 0,
samples the resident memory (VmRSS) of every process of the run every 5 s, and after
``--minutes`` of steps stops it with SIGINT (Ctrl-C). Prints, for each role, the memory
at the first sample after step 0 and at the end and its growth, and whether the summary
was written; writes ``DIR/mission.json``.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.record import stamp
from common.bus.transport import free_port

ROOT = Path(__file__).resolve().parents[1]
STEP_RE = re.compile(r"step (\d+)/(\d+)")


def run_processes(port: int) -> dict[str, int]:
    """role -> pid of every live process of the run on ``port`` (its children connect to
    tcp/127.0.0.1:<port>; launch.py listens on it)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            args = [a.decode(errors="replace") for a in (d / "cmdline").read_bytes().split(b"\0")]
        except OSError:
            continue
        if not any(f"tcp/127.0.0.1:{port}" in a for a in args):
            continue
        if "-m" in args:
            role = args[args.index("-m") + 2] if len(args) > args.index("-m") + 2 else "?"
        else:
            role = "launch"
        out[role] = int(d.name)
    return out


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def second_half(samples: list) -> float:
    """Growth over the second half of the sampled time, MB: a process that only warms up
    (allocator pools, caches filled once) grows in the first half, one that leaks in both."""
    if len(samples) < 2:
        return 0.0
    mid = samples[-1][0] / 2
    at_mid = min(samples, key=lambda s: abs(s[0] - mid))[1]
    return samples[-1][1] - at_mid


def measure(duration: float, minutes: float, out: Path, argv=None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    err_path = out / "launch.err"
    cmd = [sys.executable, str(ROOT / "launch.py"), "--duration", f"{duration:g}",
           "--out", str(out / "run"), "--listen", f"tcp/127.0.0.1:{port}"]  # fmt: skip
    t0 = time.monotonic()
    with open(err_path, "w") as err:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    ready_s = step0_s = None
    first: dict[str, float] = {}
    last: dict[str, float] = {}
    samples: dict[str, list] = {}  # role -> [(s since step 0, MB)]
    steps = 0
    try:
        end = None
        while p.poll() is None:
            text = err_path.read_text()
            if ready_s is None and "processes ready" in text:
                ready_s = time.monotonic() - t0
            found = STEP_RE.findall(text)
            if found:
                steps = int(found[-1][0])
                if step0_s is None:
                    step0_s = time.monotonic() - t0
                    end = time.monotonic() + 60 * minutes
            if step0_s is not None and time.monotonic() - t0 - step0_s >= 5:
                for role, pid in run_processes(port).items():
                    mb = rss_mb(pid)
                    if mb is not None:
                        first.setdefault(role, mb)
                        last[role] = mb
                        samples.setdefault(role, []).append((time.monotonic() - t0 - step0_s, mb))
            if end is not None and time.monotonic() >= end:
                p.send_signal(signal.SIGINT)
                break
            time.sleep(5 if step0_s is not None else 0.2)
        rc = p.wait(120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    summary = out / "run" / "summary.json"
    res = {
        "duration_s": duration,
        "minutes": minutes,
        "ready_s": ready_s,
        "step0_s": step0_s,
        "steps_done": steps,
        "exit_code": rc,
        "summary_written": summary.is_file(),
        "rms_position_error_m": None,
        "rss_mb": {
            r: {
                "first": first[r],
                "last": last.get(r),
                "growth": last[r] - first[r],
                "second_half_growth": second_half(samples[r]),
            }
            for r in sorted(first)
            if r in last
        },  # fmt: skip
    }
    if summary.is_file():  # the progress line comes every 10 %: the summary counts the steps
        done = json.loads(summary.read_text())
        res["steps_done"] = done.get("steps", steps)
        for k in ("rms_position_error_m", "joined_s", "joined_rms_position_error_m"):
            res[k] = done.get(k)
    conditions = (
        f"launch.py --duration {duration:g} (DMPC, helix, lockstep, ideal model and perfect "
        f"state), stopped with Ctrl-C after {minutes:g} min of steps; memory sampled every 5 s"
    )
    growth = [m["growth"] for m in res["rss_mb"].values()]
    figures = {
        "ready_s": ready_s,
        "step0_s": step0_s,
        "max_rss_growth_mb": max(growth) if growth else None,
        "summary_written": res["summary_written"],
        "steps_done": res["steps_done"],
    }
    res = {**stamp("mission", argv, conditions, figures), **res}
    (out / "mission.json").write_text(json.dumps(res, indent=1))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.mission", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument(
        "--duration", type=float, default=3600.0, help="the mission's length, s (default 3600)"
    )
    ap.add_argument(
        "--minutes", type=float, default=2.0, help="minutes of steps before Ctrl-C (default 2)"
    )
    ap.add_argument("--out", type=Path, default=Path("runs/bench-mission"), help="output directory")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.minutes <= 0:
        ap.error("--duration and --minutes must be positive")
    r = measure(args.duration, args.minutes, args.out, argv)
    ready = "never" if r["ready_s"] is None else f"{r['ready_s']:.1f} s"
    step0 = r["step0_s"] or float("nan")
    written = "written" if r["summary_written"] else "MISSING"
    print(
        f"mission of {r['duration_s']:g} s: all processes ready after {ready}, step 0 after "
        f"{step0:.1f} s; {r['steps_done']} steps in {r['minutes']:g} min; "
        f"exit {r['exit_code']}, summary {written}"
    )
    if r["rms_position_error_m"] is not None:
        joined = r.get("joined_s")
        print(
            f"RMS position error over the run {r['rms_position_error_m'] * 100:.3f} cm; "
            + (
                "never joined the path"
                if joined is None
                else f"joined the path at {joined:.1f} s, "
                f"{r['joined_rms_position_error_m'] * 100:.4f} cm RMS from then on"
            )
        )
    print(
        f"{'role':10s} {'RSS first MB':>12s} {'last MB':>8s} {'growth MB':>9s} {'2nd half MB':>11s}"
    )
    for role, m in r["rss_mb"].items():
        print(
            f"{role:10s} {m['first']:12.1f} {m['last']:8.1f} {m['growth']:9.1f} "
            f"{m['second_half_growth']:11.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
