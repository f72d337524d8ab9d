"""The Foxglove layout that ships with the project (``foxglove/layout.json``), built with the
Foxglove SDK's layout types so that it is in Foxglove's own format.

    python -m common.recording.layout [--robot rov0] > foxglove/layout.json

A 3D panel that follows the robot (its body, thrusters' arrows, predicted horizons, the
travelled path, the user's path and the controllers' target), plots of each step's
``dmpc.metrics`` (position error against the path and the target, thrusts against their
limits, step latency and solve times, deadline misses), the run's events in a Log panel
and the applied thrust in a raw-messages panel. Import it in Foxglove (Layouts → Import)
and open a recording: nothing else to set up. A test keeps the checked-in file equal to
this module's output and every topic it names in a real recording.
"""

from __future__ import annotations

import argparse
import json

import foxglove.layouts as fl

from common.bus.keys import FoxgloveTopics, Keys
from common.control import registry
from common.recording.foxglove import body_frame

AXES = "xyz"


def series(value: str, label: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=value, label=label, enabled=True, timestamp_method="receiveTime")


def build(robot: str = "rov0") -> fl.Layout:
    keys = Keys(robot)
    fox = FoxgloveTopics(keys.root)
    scene = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    line = fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.01)
    three_d = fl.ThreeDeePanel(
        title="robot",
        config=fl.ThreeDeeConfig(
            follow_tf=body_frame(robot),
            follow_mode="follow-position",
            topics={
                fox.scene: scene,
                fox.thrusters: scene,
                fox.horizons: scene,
                fox.path: line,
                fox.reference_path: line,
                fox.target_path: line,
            },
        ),
    )
    m = fox.metrics

    def plot(title: str, paths: list) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, show_legend=True))

    error = plot(
        "position error (cm)",
        [
            series(f"{m}.error_path_cm", "vs path"),
            series(f"{m}.error_target_cm", "vs target"),
            series(f"{m}.error_path_rms_cm", "RMS vs path, run so far"),
        ],
    )
    thrusts = plot(
        "thrust / its limit",
        [series(f"{m}.thrust_fraction[{i}]", f"T{i + 1}") for i in range(5)],
    )
    timing = plot(
        "timing (ms)",
        [series(f"{m}.step_latency_ms", "step latency")]
        + [series(f"{m}.solve_ms.{n}", f"solve {n}") for n in registry.SUBSYSTEM_NAMES],
    )
    misses = plot(
        "deadline misses",
        [series(f"{m}.deadline_misses_total", "so far"), series(f"{m}.safe_hold", "safe hold")],
    )
    log = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=fox.log))
    raw = fl.RawMessagesPanel(title="applied", config=fl.RawMessagesConfig(topic_path=keys.thrust))
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1, content=error),
            fl.SplitItem(proportion=1, content=thrusts),
            fl.SplitItem(proportion=1, content=timing),
            fl.SplitItem(proportion=1, content=misses),
        ],
    )
    bottom = fl.SplitContainer(
        direction="row",
        items=[fl.SplitItem(proportion=2, content=log), fl.SplitItem(proportion=1, content=raw)],
    )
    left = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=3, content=three_d),
            fl.SplitItem(proportion=1, content=bottom),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=left),
                fl.SplitItem(proportion=2, content=right),
            ],
        )
    )


def layout_json(robot: str = "rov0") -> str:
    """The layout as the checked-in file holds it (indented, one newline at the end)."""
    return json.dumps(json.loads(build(robot).to_json()), indent=2) + "\n"


def nodes(layout):
    """Every dict in a layout (depth first), for the readers below and the tests."""
    if isinstance(layout, dict):
        yield layout
        for v in layout.values():
            yield from nodes(v)
    elif isinstance(layout, list):
        for v in layout:
            yield from nodes(v)


def plotted(layout: dict) -> list[str]:
    """The message path of every plot series (``topic.field[i]...``)."""
    return [
        n["value"] for n in nodes(layout) if isinstance(n.get("value"), str) and "." in n["value"]
    ]


def topics_named(layout: dict) -> set[str]:
    """Every topic a layout names (3D topics, the Log's, the raw messages', the plots')."""
    found = {v.split(".", 1)[0] for v in plotted(layout)}
    for n in nodes(layout):
        if isinstance(n.get("topics"), dict):
            found.update(n["topics"])
        for k in ("topicToRender", "topicPath"):
            if isinstance(n.get(k), str):
                found.add(n[k])
    return found


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="Print the project's Foxglove layout (JSON).")
    ap.add_argument("--robot", default="rov0")
    print(layout_json(ap.parse_args().robot), end="")
