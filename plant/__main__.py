"""The plant process: ``python -m plant plant --robot rov0 --duration 40 ...``."""

from common.process.lifecycle import process_config, run_entry_point
from plant.process import build_parser, run

if __name__ == "__main__":
    run_entry_point("plant", build_parser(), run, process_config)
