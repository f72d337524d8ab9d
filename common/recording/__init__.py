"""The recording format: MCAP files of a run and the Foxglove topics derived from it."""
