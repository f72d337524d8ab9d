"""The command line of every process of a run, generated from its settings."""

from __future__ import annotations

import sys
from pathlib import Path

from common.config import RunConfig, child_argv

from .procs import ProcSpec

PYTHON = sys.executable


def connect_endpoint(listen: str) -> str:
    """The endpoint a local child connects to, for a listen endpoint (0.0.0.0 -> loopback)."""
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def process_roles(cfg: RunConfig) -> list[str]:
    """The roles of the run's processes, in the order they start."""
    return [s.role for s in process_specs(cfg, "tcp/127.0.0.1:1", Path("run.mcap"))]


def process_specs(cfg: RunConfig, connect: str, mcap: Path) -> list[ProcSpec]:
    """The recorder, the planner, the estimator (if any), the scheme's controllers, the
    plant and the viewer (``--foxglove``), each given the run's settings
    (``common.config.child_argv``) and the router to connect to."""
    settings = child_argv(cfg)
    zen = ["--connect", connect, "--mode", "client"]

    def cmd(module: str, role: str, *extra) -> list[str]:
        # -P: the current directory is not put first on the child's path, so every process
        # runs launch.py's own code (PYTHONPATH, procs.py) even where the user's directory
        # holds another checkout's packages of the same names
        return [PYTHON, "-P", "-m", module, role, *settings, *extra, *zen]

    recorder = cmd("recorder", "recorder", "--out", str(mcap))
    specs = [ProcSpec("recorder", recorder, restartable=True, tier="record")]
    # below the loop (a window of 0.4 s CPU is due every 10 s); not restarted: a new
    # planner would start the target over from the run's start
    specs.append(ProcSpec("planner", cmd("planner", "planner"), tier="plan"))
    if cfg.estimating:  # restarted, it starts over from the next measurement
        specs.append(ProcSpec("estimator", cmd("estimator", "estimator"), restartable=True))
    for name in cfg.controllers:
        specs.append(ProcSpec(name, cmd("agents", name), restartable=True))
    specs.append(ProcSpec("plant", cmd("plant", "plant")))
    if cfg.foxglove:  # the live view, below the loop; restarted, clients reconnect
        viewer = cmd("viewer", "viewer", "--serve", cfg.foxglove)
        specs.append(ProcSpec("viewer", viewer, restartable=True, tier="record"))
    return specs
