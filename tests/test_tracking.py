"""common.tracking (the summary's, the study's and the recorder's): when a run joined the
path, and its error over the whole run and from then on. Errors are written in units of
the bound B."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.tracking import JOIN_BOUND_M, error_windows, join_time

T = np.arange(6) * 0.5  # 0, 0.5, ..., 2.5 s


B = JOIN_BOUND_M


def test_the_bound_is_five_centimetres():
    assert JOIN_BOUND_M == 0.05


def test_join_time_is_the_first_time_after_which_the_error_stays_within_the_bound():
    e = [
        15 * B,
        0.5 * B,
        2.5 * B,
        0.75 * B,
        0.5 * B,
        0.25 * B,
    ]  # dips in at 0.5 s, leaves, back at 1.5 s
    assert join_time(T, e) == 1.5
    assert join_time(T, [0.5 * B] * 6) == 0.0  # on the path from the start
    assert join_time(T, [15 * B, 10 * B, 5 * B, 2.5 * B, 1.5 * B, 1.05 * B]) is None  # never joined
    assert (
        join_time(T, [15 * B, 0.5 * B, 0.5 * B, 0.5 * B, 0.5 * B, 25 * B]) is None
    )  # left again at the end
    assert (
        join_time(T, [15 * B, 0.5 * B, math.nan, 0.5 * B, 0.5 * B, 0.5 * B]) == 1.5
    )  # NaN is beyond
    assert join_time([], []) is None


def test_join_time_takes_another_bound():
    e = [15 * B, 10 * B, 5 * B, 2.5 * B, 1.5 * B, 1.05 * B]
    assert join_time(T, e, bound=3 * B) == 1.5
    assert join_time(T, e, bound=50 * B) == 0.0


def test_join_time_refuses_times_and_errors_of_different_lengths():
    with pytest.raises(ValueError):
        join_time(T, [0.1, 0.2])


def test_error_windows_give_the_whole_run_and_after_joining():
    e = np.array([15, 0.5, 2.5, 0.75, 0.5, 0.25]) * B
    w = error_windows(T, e)
    assert w["joined_s"] == 1.5 and w["join_bound_m"] == JOIN_BOUND_M
    assert w["whole"]["rms_m"] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert w["whole"]["max_m"] == pytest.approx(15 * B) and w["whole"]["mean_m"] == pytest.approx(
        e.mean()
    )
    after = e[3:]  # the samples at t >= 1.5 s
    assert w["joined"]["rms_m"] == pytest.approx(np.sqrt(np.mean(after**2)))
    assert w["joined"]["max_m"] == pytest.approx(0.75 * B) and w["joined"]["max_m"] < JOIN_BOUND_M


def test_a_run_that_never_joined_has_no_joined_figures():
    w = error_windows(T, [15 * B, 10 * B, 5 * B, 2.5 * B, 1.5 * B, 1.05 * B])
    assert w["joined_s"] is None
    assert w["joined"] == {"rms_m": None, "max_m": None, "mean_m": None}
    assert w["whole"]["max_m"] == pytest.approx(15 * B)


def test_no_samples_no_figures():
    w = error_windows([], [])
    assert w["joined_s"] is None and w["whole"]["rms_m"] is None and w["joined"]["rms_m"] is None
