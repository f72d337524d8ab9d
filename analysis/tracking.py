"""The tracking figures (whole run, joined): kept in ``common.tracking``, which the
recorder's derived metrics share."""

from common.tracking import JOIN_BOUND_M, error_windows, join_time

__all__ = ["JOIN_BOUND_M", "error_windows", "join_time"]
