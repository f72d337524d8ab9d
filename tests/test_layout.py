"""The Foxglove layout that ships (foxglove/layout.json): built with the Foxglove SDK's
layout types, current, and naming only topics that a real run's recording has."""

from __future__ import annotations

import json
import re

from e2e import ROOT, run_launch

from common.bus.keys import FoxgloveTopics
from common.recording.layout import layout_json, nodes, plotted, topics_named
from common.recording.mcap_io import read_recording

SHIPPED = ROOT / "foxglove" / "layout.json"


def test_the_shipped_layout_is_the_generated_one():
    """Regenerate with: python -m common.recording.layout > foxglove/layout.json"""
    assert SHIPPED.read_text() == layout_json()


def test_every_topic_of_the_layout_is_in_a_runs_recording(tmp_path):
    layout = json.loads(SHIPPED.read_text())
    panels = [n["panelType"] for n in nodes(layout["content"]) if n.get("type") == "panel"]
    assert {"ThreeDee", "Plot", "Log", "RawMessages"} <= set(panels), panels
    named = topics_named(layout)
    fox = FoxgloveTopics("dmpc/rov0")
    drawn = {fox.scene, fox.thrusters, fox.horizons, fox.path, fox.reference_path, fox.target_path}
    assert drawn | {fox.metrics, fox.log, "dmpc/rov0/thrust"} <= named, named
    out = tmp_path / "run"
    p, _ = run_launch(out, "--duration", "3")
    assert p.returncode == 0, p.stderr[-2000:]
    entries = read_recording(str(out / "run.mcap")).entries
    recorded = {e.topic for e in entries}
    assert named <= recorded, sorted(named - recorded)
    # every plotted value is a number in the recording's last message on its topic
    last = {e.topic: e.data for e in entries if isinstance(e.data, dict)}
    for value in plotted(layout):
        topic, _, fields = value.partition(".")
        msg = last[topic]
        for name, index in re.findall(r"([^.\[\]]+)(?:\[(\d+)\])?", fields):
            msg = msg[name] if index == "" else msg[name][int(index)]
        assert isinstance(msg, (int, float)), (value, msg)
