"""Process plumbing: the command line, scheduling tiers."""
