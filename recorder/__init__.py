"""The recorder process: every message of a run, and its Foxglove view, into MCAP."""
