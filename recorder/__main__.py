"""The recorder process: ``python -m recorder recorder --out run.mcap --robot rov0 ...``."""

from common.process.lifecycle import process_config, process_parser, run_entry_point
from recorder.process import run

DESCRIPTION = "Record every message of a run to MCAP, with the Foxglove topics derived from it."

if __name__ == "__main__":
    parser = process_parser("recorder", DESCRIPTION, ["recorder"])
    parser.add_argument(
        "--out", required=True, metavar="FILE.mcap", help="the MCAP file to write (overwritten)"
    )
    run_entry_point("recorder", parser, run, process_config)
