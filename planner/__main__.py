"""The planner process: ``python -m planner planner --robot rov0 --reference helix ...``."""

from common.process.lifecycle import process_config, run_entry_point
from planner.process import build_parser, run

if __name__ == "__main__":
    run_entry_point("planner", build_parser(), run, process_config)
