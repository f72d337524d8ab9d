"""The transfer to a requested path that starts out of reach (common.reference.transfer),
and the planner's windows that fly it (common.reference.windows ``new_path``)."""

from __future__ import annotations

import numpy as np
import pytest

from common.model.params import DT, INITIAL_STATE, RobotParams
from common.reference.path import HelixPath, PathError, SampledPath
from common.reference.transfer import (
    REACH_M,
    TRANSFER_ACCEL_M_S2,
    TRANSFER_SPEED_M_S,
    TransferPath,
    plan_transfer,
)
from common.reference.windows import Planner

P = RobotParams()


def line(start, velocity, duration: float = 15.0) -> SampledPath:
    """A straight path from ``start`` at ``velocity`` (m/s) for ``duration`` s."""
    t = np.arange(0.0, duration + 1e-9, 0.1)
    return SampledPath(t, np.asarray(start) + t[:, None] * np.asarray(velocity), "line")


@pytest.mark.parametrize(
    "p0, v0, offset",
    [
        ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.5, 0.0, 0.0)),  # from rest, 0.5 m ahead
        ((0.2, -0.3, 2.0), (0.12, -0.2, 0.1), (-1.0, -1.0, 0.0)),  # moving, 1.4 m behind
        ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, -2.0)),  # 2 m straight up
    ],
)
def test_a_transfer_matches_both_ends_within_its_bounds_and_is_the_shortest(p0, v0, offset):
    path = line(np.asarray(p0) + offset, (0.1, 0.0, 0.02))
    a0 = (0.0, 0.05, 0.0)
    tr, t_path = plan_transfer(p0, v0, a0, path, "joined", DT, psi0=0.3)
    assert t_path == 0.0 and isinstance(tr, TransferPath)
    n = round(tr.end_time / DT)
    assert abs(n * DT - tr.end_time) < 1e-9  # a whole number of samples
    pos, vel, acc = tr.derivatives(np.array([0.0, tr.end_time]))
    start = path.derivatives(np.array([0.0]))
    assert np.allclose(pos[0], p0) and np.allclose(vel[0], v0) and np.allclose(acc[0], a0)
    for got, want in zip((pos[1], vel[1], acc[1]), start, strict=True):
        assert np.allclose(got, want[0], atol=1e-9)
    top = max(TRANSFER_SPEED_M_S, 1.05 * max(np.linalg.norm(v0), np.linalg.norm(start[1][0])))
    v_peak, a_peak = tr.peaks()
    assert v_peak <= top * (1 + 1e-6) and a_peak <= TRANSFER_ACCEL_M_S2 * (1 + 1e-6)
    # the shortest, to the search's stride (a sample, or 2 % of a long transfer)
    m = max(1, n - max(1, n // 50) - 1)
    shorter = TransferPath(p0, v0, a0, start[0][0], start[1][0], start[2][0], m * DT)
    v_s, a_s = shorter.peaks()
    assert v_s > top * (1 + 1e-6) or a_s > TRANSFER_ACCEL_M_S2 * (1 + 1e-6)
    # 0.5 m from rest: 7.6 s (the acceleration bounds it); 2 m: 18.8 s (the speed)
    d = float(np.linalg.norm(offset))
    assert 0.8 * 1.875 * d / top - DT <= tr.end_time <= 1.4 * max(1.875 * d / top, 7.6 * d**0.5)


def test_a_long_transfer_from_a_turning_target_starts_from_zero_acceleration():
    """2 m ahead of the target turning on the helix at t = 20 s (0.27 m/s, 0.125 m/s^2
    centripetal): a quintic that keeps that acceleration bulges the more the longer it
    is, and none of any length keeps to the speed bound; the transfer then starts from
    zero acceleration (the planner rejected such a path before)."""
    planner, _ = _helix_planner(210)
    here = planner.target_at(200)
    path = line(here[:3] + np.array([2.0, 0.0, 0.0]), (0.05, 0.05, 0.02))
    w, begin = planner.new_path(200, path)
    tr = planner.segment_at(200).path
    assert tr.name == "transfer" and begin == 200 + round(tr.end_time / DT) and w.ok
    assert np.allclose(tr.derivatives(np.array([0.0]))[2][0], 0.0)
    v_peak, a_peak = tr.peaks()
    assert v_peak <= 1.05 * 0.27 and a_peak <= TRANSFER_ACCEL_M_S2 * (1 + 1e-6)
    assert 10.0 < tr.end_time < 20.0  # measured 15.0 s (2026-12-24)


def test_a_start_within_reach_is_joined_at_once_and_a_bad_clock_is_refused():
    path = line((0.0, 0.0, 1.0 + 0.9 * REACH_M), (0.1, 0, 0))
    assert plan_transfer((0, 0, 1), (0, 0, 0), (0, 0, 0), path, "joined", DT) == (None, 0.0)
    with pytest.raises(PathError, match="clock must be one of"):
        plan_transfer((0, 0, 1), (0, 0, 0), (0, 0, 0), path, "later", DT)


def test_with_the_receipts_clock_the_transfer_meets_the_path_where_it_has_got_to():
    path = line((1.0, 0.0, 1.0), (0.05, 0.0, 0.0), duration=30.0)
    tr, t_path = plan_transfer((0, 0, 1), (0, 0, 0), (0, 0, 0), path, "receipt", DT)
    assert t_path == pytest.approx(tr.end_time)
    end = tr.derivatives(np.array([tr.end_time]))
    want = path.derivatives(np.array([t_path]))
    assert np.allclose(end[0], want[0]) and np.allclose(end[1], want[1])
    # a path that runs away faster than a transfer may fly is never reached
    gone = line((1.0, 0.0, 1.0), (0.25, 0.0, 0.0), duration=10.0)
    with pytest.raises(PathError, match="before the path ends"):
        plan_transfer((0, 0, 1), (0, 0, 0), (0, 0, 0), gone, "receipt", DT)


def _helix_planner(until: int) -> tuple[Planner, list]:
    planner = Planner(P, HelixPath(), DT, 6)
    windows = [planner.first(INITIAL_STATE)]
    while planner.last.end < until:
        windows.append(planner.ahead())
    return planner, windows


@pytest.mark.parametrize("offset", [(1.0, 0.0, 0.0), (0.0, -1.5, 0.5)])
def test_the_target_flies_a_transfer_level_follows_the_path_and_holds_its_end(offset):
    """A path 1-1.6 m from the target at t = 20 s of the helix: the target flies the
    transfer within a centimetre of it, at the attitude the helix itself needs (roll 0.24,
    pitch 0.48 rad), from the step the answer names follows the path, within a
    millimetre, from its time 0, and once the path has ended (6 s) holds its end point."""
    k0 = 200
    planner, _ = _helix_planner(k0 + 10)
    here = planner.target_at(k0)
    path = line(here[:3] + np.asarray(offset), (0.1, 0.0, 0.02), duration=6.0)
    w, begin = planner.new_path(k0, path)
    windows = [w]
    end = begin + 120  # the path's 6 s and 6 s after it
    while planner.last.end < end:
        windows.append(planner.ahead())
    assert all(v.ok for v in windows), [v.status for v in windows]
    X = np.vstack([v.x[: planner.commit] for v in windows])[: end - k0]
    ks = np.arange(k0, end)
    pos, *_ = planner.reference(ks)
    seg = planner.segment_at(begin)
    assert seg.path is path and seg.from_k == begin and seg.path_t0 == 0.0
    assert planner.segment_at(begin - 1).path.name == "transfer"
    dev = np.linalg.norm(X[:, :3] - pos, axis=1)
    on_path = (ks >= begin) & (ks < begin + 30)  # (then it slows for the end, ahead of it)
    held = ks >= begin + 90  # 3 s after its end
    print(
        f"\ntransfer {offset}: {(begin - k0) * DT:.1f} s; target off its reference by "
        f"{100 * dev[ks < begin].max():.2f} cm in the transfer, "
        f"{1000 * dev[on_path].max():.2f} mm on the path's first 3 s, "
        f"{100 * dev[ks >= begin].max():.2f} cm at most from there, "
        f"{1000 * dev[held].max():.2f} mm from its end 3 s after it; "
        f"|roll| {abs(X[:, 3]).max():.2f}, |pitch| {abs(X[:, 4]).max():.2f} rad"
    )
    assert np.allclose(pos[ks >= begin], path.position((ks[ks >= begin] - begin) * DT), atol=1e-9)
    # measured 0.38-0.49 cm and 0.3-0.65 mm, roll 0.24 and pitch 0.48 rad: the helix's
    # own trim, never more (2026-12-24; a transfer from the target at rest, its
    # acceleration not matched, pitched it to 0.66 rad and spun it at 2.6 rad/s)
    assert dev[ks < begin].max() < 0.015 and dev[on_path].max() < 2e-3
    assert dev[ks >= begin].max() < 0.02
    assert abs(X[:, 3]).max() < 0.3 and abs(X[:, 4]).max() < 0.55
    # the end held (before, a target past a requested path's end drifted 0.8 m off)
    assert dev[held].max() < 0.01 and np.abs(X[held, 6:9]).max() < 0.01
