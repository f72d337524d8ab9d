"""The plant process: ``python -m plant plant --robot rov0 --duration 40 ...``."""

from common.process.lifecycle import process_config, process_parser, run_entry_point
from plant.process import run

DESCRIPTION = (
    "The simulated robot in oil: owns the clock, applies the controllers' plans, publishes "
    "the state. It takes the run's settings as launch.py passes them."
)

if __name__ == "__main__":
    parser = process_parser("plant", DESCRIPTION, ["plant"])
    parser.add_argument(
        "--wait-for",
        default="recorder",
        metavar="ROLES",
        help="comma-separated roles besides the controllers to wait for ('' for none; "
        "default recorder)",
    )
    run_entry_point("plant", parser, run, process_config)
