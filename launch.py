#!/usr/bin/env python3
"""Start a whole run: planner, plant, the scheme's controllers and recorder, each a process.

    python launch.py                      # DMPC on the paper's helix, 40 s, lockstep clock
    python launch.py --reference path.csv --duration 60 --out runs/mine
    python launch.py study --out DIR      # the paper's experiments and their report
    python launch.py report RUN ... --out DIR
    python launch.py goto --connect ENDPOINT path.csv   # a new path for a running run
    python launch.py certs --out DIR      # certificates for --secure DIR
    python launch.py --remote pitch,yaw ... # and on the other host:
    python launch.py join --roles pitch,yaw --connect tls/<this host>:7447 --secure DIR
    python launch.py router --listen tls/0.0.0.0:7447 --secure DIR --robot rov0 --robot rov1

Every setting is declared once, in ``common.config.RunConfig``; the run itself is
``supervisor.run``.
"""

from __future__ import annotations

import argparse
import sys

from analysis import commands
from common import config
from common.bus.transport import add_zenoh_args
from common.process.cli import Parser
from common.process.lifecycle import run_entry_point
from supervisor.run import LaunchConfig, run


def build_parser() -> Parser:
    ap = Parser(
        prog="launch.py",
        description="Run the transformer inspection robot under distributed MPC: planner, "
        "plant, five subsystem agents and an MCAP recorder, as OS processes over Zenoh.",
        epilog="Also: 'python launch.py study --out DIR' runs the paper's experiments and "
        "writes the report; 'python launch.py report RUN.mcap ... --out DIR' draws the "
        "paper's figures from recordings; 'python launch.py goto --connect ENDPOINT "
        "FILE.csv' gives a running run a new path; 'python launch.py certs --out DIR' writes "
        "the certificates of a --secure run.",
    )
    config.add_arguments(ap)
    add_zenoh_args(ap, mode_default="router")
    ap.add_argument(
        "--router",
        metavar="ENDPOINT",
        help="run on a fleet's router ('launch.py router') at ENDPOINT instead of running "
        "one: launch.py and every process of the run connect to it",
    )
    return ap


def launch_config(args: argparse.Namespace) -> LaunchConfig:
    """The run's configuration from launch.py's flags (ValueError: one line, exit 2)."""
    run_cfg = config.from_args(args)
    zen = (tuple(args.listen), tuple(args.connect), args.zenoh_config, args.mode, args.router)
    return LaunchConfig(run_cfg, *zen).validate()


if __name__ == "__main__":
    if sys.argv[1:2] == ["study"]:
        run_entry_point("launch.py study", commands.study_parser(), commands.study)
    elif sys.argv[1:2] == ["report"]:
        run_entry_point("launch.py report", commands.report_parser(), commands.report)
    elif sys.argv[1:2] == ["certs"]:
        from common.security import certs

        run_entry_point("launch.py certs", certs.certs_parser(), certs.certs)
    elif sys.argv[1:2] == ["join"]:
        from supervisor import join

        run_entry_point("launch.py join", join.join_parser(), join.join)
    elif sys.argv[1:2] == ["router"]:
        from supervisor import router

        run_entry_point("launch.py router", router.router_parser(), router.router)
    elif sys.argv[1:2] == ["goto"]:
        from planner import goto

        run_entry_point("launch.py goto", goto.goto_parser(), goto.goto)
    else:
        run_entry_point("launch.py", build_parser(), run, launch_config)
