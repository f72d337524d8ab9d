"""The Foxglove layout that ships (foxglove/layout.json): built with the Foxglove SDK's
layout types, current, and naming only topics that a real run's recording has."""

from __future__ import annotations

import json

from e2e import ROOT, run_launch

from common.recording.layout import layout_json, topics_named
from common.recording.mcap_io import read_recording

SHIPPED = ROOT / "foxglove" / "layout.json"


def test_the_shipped_layout_is_the_generated_one():
    """Regenerate with: python -m common.recording.layout > foxglove/layout.json"""
    assert SHIPPED.read_text() == layout_json()


def test_every_topic_of_the_layout_is_in_a_runs_recording(tmp_path):
    layout = json.loads(SHIPPED.read_text())
    panels = []

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "panel":
                panels.append(node["panelType"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(layout["content"])
    assert {"ThreeDee", "Plot", "Log", "RawMessages"} <= set(panels), panels
    named = topics_named(layout)
    assert len(named) >= 10, named
    out = tmp_path / "run"
    p, _ = run_launch(out, "--duration", "3")
    assert p.returncode == 0, p.stderr[-2000:]
    recorded = {e.topic for e in read_recording(str(out / "run.mcap")).entries}
    assert named <= recorded, sorted(named - recorded)
