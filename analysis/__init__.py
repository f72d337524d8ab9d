"""Analysis of recordings: the run summary, the paper's figures and report."""
