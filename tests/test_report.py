"""The report builds from recordings alone: figures exist and are not blank, and its
numbers are the recordings' (recomputed here independently)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from e2e import ROOT, run_launch

from common.recording.mcap_io import read_messages


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Four short lockstep runs (the report's figures need the runs, not their length)."""
    base = tmp_path_factory.mktemp("study")
    runs = {}
    for name, flags in {
        "dmpc": ["--duration", "6"],
        "bsc": ["--controller", "bsc", "--duration", "6"],
        "cmpc": ["--controller", "cmpc", "--duration", "6"],
        "dmpc_dist": ["--duration", "6", "--disturbance", "paper"],
    }.items():
        proc, _ = run_launch(base / name, *flags)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs[name] = base / name / "run.mcap"
    return runs


def rms_from(mcap):
    """The whole run's RMS error against the path, from the recorded ground truth."""
    st = [m.data for m in read_messages(str(mcap), valid_only=True) if m.topic.endswith("/truth")]
    e = [np.linalg.norm(np.subtract(s["eta"][:3], s["eta_ref"][:3])) for s in st]
    return float(np.sqrt(np.mean(np.square(e))))


def test_report_from_recordings(recordings, tmp_path):
    out = tmp_path / "report"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "launch.py"),
            "report",
            *map(str, recordings.values()),
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    md = (out / "report.md").read_text()
    data = json.loads((out / "report.json").read_text())
    for fig in (
        "fig3_trajectories.png",
        "fig4_axes.png",
        "fig6_controls.png",
        "fig7_trajectories_disturbance.png",
        "fig8_axes_disturbance.png",
    ):
        assert fig in data["figures"] and f"]({fig})" in md
        png = out / fig
        assert png.stat().st_size > 10_000
        import matplotlib.image as mpimg

        img = mpimg.imread(str(png))
        assert img[..., :3].std() > 0.05  # not blank
    # every run's error in the report is the recording's
    by_path = {r["path"]: r for r in data["runs"]}
    for mcap in recordings.values():
        rms = rms_from(mcap)
        assert by_path[str(mcap)]["rms_position_error_m"] == pytest.approx(rms, rel=1e-12)
        assert f"{rms * 100:.2f} cm" in md
    assert "Table 2" in md and "0.093" in md
    # Table 2's CMPC figure is the mean of the recorded solve times (after step 0)
    solves = [
        m.data["solve_ms"]
        for m in read_messages(str(recordings["cmpc"]), valid_only=True)
        if m.topic.endswith("/plan/cmpc") and m.data["seq"] > 0
    ]
    assert data["table2_ms"]["cmpc"] == pytest.approx(float(np.mean(solves)), rel=1e-12)
    assert f"| CMPC | {np.mean(solves):.3f} |" in md


def test_report_rejects_a_missing_recording(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "launch.py"),
            "report",
            str(tmp_path / "none.mcap"),
            "--out",
            str(tmp_path / "r"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "recording not found" in proc.stderr


def test_summary_takes_the_first_copy_of_a_step():
    """A re-sent, duplicated or replayed state/plan/thrust counts once: the first copy."""
    from analysis.summary import summarise

    def st(k, x):
        return {
            "seq": k,
            "t": k * 0.1,
            "eta": [x, 0, 0, 0, 0, 0],
            "nu": [0] * 6,
            "eta_ref": [0] * 6,
            "nu_ref": [0] * 6,
            "final": False,
        }

    recs = [("dmpc/rov0/state", 1, 1, st(k, 0.0)) for k in range(150)]
    recs += [
        ("dmpc/rov0/state", 2, 2, st(120, 5.0)),
        ("dmpc/rov0/state", 2, 2, st(130, 5.0)),
    ]  # replays, far off
    s = summarise(recs, "dmpc", "x.mcap")
    assert s["rms_position_error_m"] == 0.0 and s["max_position_error_m"] == 0.0


def test_the_summary_names_the_steps_a_stream_lost_on_the_way_to_the_recorder():
    """A recording whose plant streams have gaps (messages dropped on the bus): the
    summary lists each stream's missing steps; a whole recording lists none."""
    from analysis.summary import summarise, unrecorded

    def msg(k):
        return {"seq": k, "t": k * 0.1, "plans_in_ns": 2, "state_stamp_ns": 1}

    whole = [(f"dmpc/rov0/{kind}", 1, 1, msg(k)) for kind in ("thrust", "state") for k in range(10)]
    assert unrecorded(whole) == {}
    lost = [r for r in whole if not (r[0].endswith("thrust") and r[3]["seq"] in (3, 4))]
    lost += [("dmpc/rov0/event/plant", 1, 1, msg(4))]  # not a per-step stream
    assert unrecorded(lost) == {"thrust": [3, 4]}
    states = [(r[0], r[1], r[2], {**r[3], "eta": [0] * 6, "eta_ref": [0] * 6, "nu": [0] * 6})
              for r in lost if r[0].endswith("state")]  # fmt: skip
    rest = [r for r in lost if not r[0].endswith("state")]
    assert summarise(states + rest, "dmpc", "x.mcap")["unrecorded"] == {"thrust": [3, 4]}
