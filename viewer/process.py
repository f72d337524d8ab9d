"""The viewer process: the run served live to the Foxglove app until SIGINT or SIGTERM.

launch.py starts it with ``--foxglove [HOST:]PORT`` and keeps it (and only it) running
after the run has ended, until Ctrl-C, so that the app keeps what it was shown and a
client that connects late still gets the scene. Its own process, below the control tier:
the control loop never waits on a viewer or its clients (``viewer.core``).
"""

from __future__ import annotations

from common.bus.keys import Keys
from common.model.plant_params import load_plant_params
from common.process.cli import parse_address
from common.process.lifecycle import ProcessConfig, log, node_process, process_parser

from .core import ROLE, LiveView


def build_parser():
    description = (
        "Serve a run live to the Foxglove app (Open connection -> Foxglove WebSocket) with "
        "the topics of its recording, on simulated time."
    )
    ap = process_parser(ROLE, description, [ROLE])
    ap.add_argument(
        "--serve",
        required=True,
        metavar="[HOST:]PORT",
        help="where the WebSocket server listens (host default 127.0.0.1; 0.0.0.0: every "
        "interface)",
    )
    return ap


def run(config: ProcessConfig) -> int:
    """Serve until SIGINT or SIGTERM; 0, or 1 if serving failed."""
    host, port = parse_address(config.args.serve)
    cfg = config.run
    geometry = load_plant_params(cfg.plant_params).robot.geometry  # the simulated thrusters
    view = LiveView(Keys(cfg.robot), host, port, geometry, name=f"transformer-dmpc {cfg.robot}")
    try:
        with node_process(ROLE, cfg.robot, config.zenoh, clock=cfg.clock) as (node, stop):
            for key in view.subscriptions():
                node.subscribe(key, view.on_sample, in_order=True)  # as the run sent them
            view.start()
            node.declare_ready()
            log(ROLE, f"serving the run live on {view.url} (Foxglove: Open connection)")
            while not stop.wait(0.2) and view.error is None:
                pass
    finally:
        view.stop()
    if view.error is not None:
        log(ROLE, f"error: {view.error!r}; {view.describe()}")
        return 1
    log(ROLE, f"stopped: {view.describe()}")
    return 0
