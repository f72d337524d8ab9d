"""The command line of the project: ``transformer-dmpc SUBCOMMAND …`` once installed, and
``python launch.py …`` in a checkout (where ``run`` is implied). Each subcommand keeps its
own parser in the module that does its work; this module only names them.

    transformer-dmpc run [--config FILE.toml] [flags]   # a run (launch.py's flags)
    transformer-dmpc study --out DIR                    # the paper's experiments, report
    transformer-dmpc report RUN ... --out DIR           # the paper's figures from recordings
    transformer-dmpc results [--quick] --out DIR        # every figure the docs quote
    transformer-dmpc replay RUN --connect ENDPOINT      # a recording back on the bus
    transformer-dmpc goto --connect ENDPOINT FILE.csv   # a new path for a running run
    transformer-dmpc certs --out DIR                    # certificates for --secure DIR
    transformer-dmpc join --roles pitch,yaw --connect tls/HOST:7447 --secure DIR
    transformer-dmpc router --listen tls/0.0.0.0:7447 --secure DIR --robot rov0 --robot rov1
"""

from __future__ import annotations

import argparse
import importlib
import sys
from importlib import metadata

from common import config, runfile
from common.bus.transport import add_zenoh_args
from common.process.cli import Parser
from common.process.lifecycle import run_entry_point

#: the installed command's name
COMMAND = "transformer-dmpc"


class RunParser(Parser):
    """The run's parser: the settings of ``--config FILE`` become its defaults, so that a
    flag given beside it overrides the file."""

    def parse_args(self, args=None, namespace=None):
        argv = sys.argv[1:] if args is None else list(args)
        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--config")
        known, _ = pre.parse_known_args(argv)
        if known.config:
            try:
                self.set_defaults(**runfile.load(known.config))
            except ValueError as exc:
                self.error(str(exc))
        return super().parse_args(argv, namespace)


def run_parser(prog: str = "launch.py") -> Parser:
    ap = RunParser(
        prog=prog,
        description="Run the transformer inspection robot under distributed MPC: planner, "
        "plant, five subsystem agents and an MCAP recorder, as OS processes over Zenoh. "
        "The run's directory (--out, else runs/<timestamp> under the current directory) "
        "gets run.mcap, summary.json, run.toml and the processes' logs.",
        epilog=f"Other subcommands: {', '.join(c for c in COMMANDS if c != 'run')} "
        f"('{prog.split()[0]} SUBCOMMAND --help').",
    )
    ap.add_argument(
        "--config",
        metavar="FILE.toml",
        help="read the run's settings from a run file (TOML, the settings by name; flags "
        "given beside it override it); every run writes its own as <out>/run.toml",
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


def launch_config(args: argparse.Namespace):
    """The run's configuration from its flags (ValueError: one line, exit 2)."""
    from supervisor.run import LaunchConfig

    run_cfg = config.from_args(args)
    zen = (tuple(args.listen), tuple(args.connect), args.zenoh_config, args.mode, args.router)
    return LaunchConfig(run_cfg, *zen).validate()


#: subcommand -> (what it does, module, its parser factory, its function); imported lazily
COMMANDS = {
    "run": ("a run: planner, plant, controllers, recorder", "supervisor.cli", "run_parser", ""),
    "study": ("the paper's experiments and their report", "analysis.commands", "study_parser",
              "study"),
    "report": ("the paper's figures and tables from recordings", "analysis.commands",
               "report_parser", "report"),
    "results": ("every figure the README and docs quote, regenerated", "analysis.results",
                "results_parser", "results"),
    "replay": ("a recording back onto the bus, with its timing", "recorder.replay",
               "replay_parser", "replay"),
    "goto": ("a new path for a running run", "planner.goto", "goto_parser", "goto"),
    "certs": ("the certificates of a --secure run", "common.security.certs", "certs_parser",
              "certs"),
    "join": ("run some of a run's roles on this host", "supervisor.join", "join_parser", "join"),
    "router": ("a fleet's router for several robots' runs", "supervisor.router",
               "router_parser", "router"),
}  # fmt: skip


def _command(name: str):
    """(parser factory, function, configure) of subcommand ``name``."""
    if name == "run":
        from supervisor.run import run

        return run_parser, run, launch_config
    _, module, parser, fn = COMMANDS[name]
    mod = importlib.import_module(module)
    return getattr(mod, parser), getattr(mod, fn), None


def version() -> str:
    try:
        return metadata.version(COMMAND)
    except metadata.PackageNotFoundError:  # a checkout that was never installed
        return "unknown (not installed)"


def top_parser(prog: str) -> Parser:
    ap = Parser(
        prog=prog,
        description="Distributed MPC for a five-thruster transformer inspection robot, over "
        "Eclipse Zenoh, recorded to MCAP. 'SUBCOMMAND --help' says more.",
    )
    ap.add_argument("--version", action="version", version=f"{COMMAND} {version()}")
    sub = ap.add_subparsers(dest="command", metavar="SUBCOMMAND", required=True)
    for name, (text, *_) in COMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return ap


def main(argv: list[str] | None = None, prog: str = COMMAND, default: str | None = None):
    """Dispatch ``argv`` to its subcommand (``default`` when the first word is none, as
    launch.py's ``run``); exits with the subcommand's code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in COMMANDS:
        name, rest = argv[0], argv[1:]
    elif default is not None and not (argv and argv[0] == "--version"):
        name, rest = default, argv
    else:
        top_parser(prog).parse_args(argv[:1] or ["--help"])
        return
    factory, fn, configure = _command(name)
    sub_prog = prog if name == default and (not argv or argv[0] != name) else f"{prog} {name}"
    parser = factory(sub_prog) if name == "run" else factory()
    parser.prog = sub_prog
    run_entry_point(sub_prog, parser, fn, configure or (lambda a: a), argv=rest)
