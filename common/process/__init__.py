"""Process plumbing: the lifecycle of every process, the command line, scheduling tiers."""
