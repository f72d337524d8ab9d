"""The estimator process: ``python -m estimator estimator --robot rov0 --sensors default ...``."""

from common.process.lifecycle import process_config, run_entry_point
from estimator.process import build_parser, run

if __name__ == "__main__":
    run_entry_point("estimator", build_parser(), run, process_config)
