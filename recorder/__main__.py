"""The recorder process: ``python -m recorder recorder --robot rov0 --out run.mcap ...``."""

import sys

from recorder.core import config_from_argv, log, main

if __name__ == "__main__":
    _config = config_from_argv()
    try:
        sys.exit(main(_config))
    except ValueError as _exc:
        log(f"error: {_exc}")
        sys.exit(2)
