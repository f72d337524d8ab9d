"""A controller process: ``python -m agents NAME --robot rov0 ...`` (one per controller)."""

from agents.process import run
from common.control import registry
from common.process.lifecycle import process_config, process_parser, run_entry_point

DESCRIPTION = (
    "One controller of a run: a subsystem NMPC of the distributed MPC, or a baseline "
    "deciding all five inputs. It takes the run's settings as launch.py passes them."
)

if __name__ == "__main__":
    parser = process_parser("agents", DESCRIPTION, registry.NAMES)
    run_entry_point("agents", parser, run, process_config)
