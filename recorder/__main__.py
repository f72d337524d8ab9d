"""The recorder process: ``python -m recorder recorder --out run.mcap --robot rov0 ...``."""

from common.process.lifecycle import process_config, run_entry_point
from recorder.process import build_parser, run

if __name__ == "__main__":
    run_entry_point("recorder", build_parser(), run, process_config)
