"""The viewer process: ``python -m viewer viewer --serve [HOST:]PORT --robot rov0 ...``."""

from common.process.lifecycle import process_config, run_entry_point
from viewer.process import build_parser, run

if __name__ == "__main__":
    run_entry_point("viewer", build_parser(), run, process_config)
