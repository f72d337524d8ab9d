"""References: paths (helix or CSV), the feasible trajectory optimised from a path, the
run's target."""
