"""A controller process: ``python -m agents NAME --robot rov0 ...`` (one per controller)."""

from agents.process import build_parser, run
from common.process.lifecycle import process_config, run_entry_point

if __name__ == "__main__":
    run_entry_point("agents", build_parser(), run, process_config)
