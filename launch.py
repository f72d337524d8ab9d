#!/usr/bin/env python3
"""Start a whole run: planner, plant, the scheme's controllers and recorder, each a process.

    python launch.py                      # DMPC on the paper's helix, 40 s, lockstep clock
    python launch.py --reference path.csv --duration 60 --out runs/mine
    python launch.py --config examples/paper.toml      # the settings from a run file
    python launch.py study --out DIR      # the paper's experiments and their report
    python launch.py report RUN ... --out DIR
    python launch.py goto --connect ENDPOINT path.csv   # a new path for a running run
    python launch.py certs --out DIR      # certificates for --secure DIR
    python launch.py --remote pitch,yaw ... # and on the other host:
    python launch.py join --roles pitch,yaw --connect tls/<this host>:7447 --secure DIR
    python launch.py router --listen tls/0.0.0.0:7447 --secure DIR --robot rov0 --robot rov1

The checkout's entry point to the installed command ``transformer-dmpc`` (the same
subcommands, ``run`` implied here: ``supervisor.cli``). Every setting is declared once, in
``common.config.RunConfig``; the run itself is ``supervisor.run``.
"""

from __future__ import annotations

from supervisor.cli import launch_config, main
from supervisor.cli import run_parser as build_parser

__all__ = ["build_parser", "launch_config"]

if __name__ == "__main__":
    main(prog="launch.py", default="run")
