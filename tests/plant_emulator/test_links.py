"""Link motion: the paper's cosine profile, constant, waypoint spline; derivatives analytic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.links import ConstantLinks, CosineLinks, WaypointLinks

DEG = math.pi / 180
PAPER = CosineLinks((30 * DEG, 120 * DEG, 90 * DEG), (15 * DEG, -30 * DEG, -45 * DEG),
                    math.pi / 4)
WAYPOINTS = WaypointLinks(np.array([0.0, 1.0, 2.5, 4.0]),
                          np.array([[0.5, 2.0, 1.5], [0.7, 1.8, 1.0], [0.6, 1.5, 0.4],
                                    [0.9, 1.9, 0.8]]))
KINDS = [PAPER, ConstantLinks((0.1, 0.2, 0.3)), WAYPOINTS]


def test_paper_profile_values():
    # Section 4: q = [30 + 15(1 - cos(pi t/4)), 120 - 30(1 - cos(pi t/4)), 90 - 45(1 - cos)] deg
    for t in (0.0, 1.0, 4.0, 6.3):
        c = 1 - math.cos(math.pi * t / 4)
        assert PAPER.q(t) == pytest.approx(((30 + 15 * c) * DEG, (120 - 30 * c) * DEG,
                                            (90 - 45 * c) * DEG))
    assert PAPER.q(4.0) == pytest.approx((60 * DEG, 60 * DEG, 0.0), abs=1e-12)


@pytest.mark.parametrize("links", KINDS, ids=["cosine", "constant", "waypoints"])
@pytest.mark.parametrize("t", [0.3, 1.7, 3.2])
def test_derivatives_match_finite_differences(links, t):
    h = 1e-5
    fd1 = (np.array(links.q(t + h)) - np.array(links.q(t - h))) / (2 * h)
    fd2 = (np.array(links.q_dot(t + h)) - np.array(links.q_dot(t - h))) / (2 * h)
    np.testing.assert_allclose(links.q_dot(t), fd1, atol=1e-7)
    np.testing.assert_allclose(links.q_ddot(t), fd2, atol=1e-6)


@pytest.mark.parametrize("links", KINDS, ids=["cosine", "constant", "waypoints"])
def test_vector_sample_equals_scalar_calls(links):
    ts = np.array([0.0, 0.4, 1.0, 2.2, 3.9, 5.0])
    q, qd, qdd = links.sample(ts)
    assert q.shape == qd.shape == qdd.shape == (6, 3)
    for k, t in enumerate(ts):
        np.testing.assert_allclose(q[k], links.q(t), atol=1e-14)
        np.testing.assert_allclose(qd[k], links.q_dot(t), atol=1e-14)
        np.testing.assert_allclose(qdd[k], links.q_ddot(t), atol=1e-14)


def test_waypoints_pass_through_knots_with_smooth_derivatives():
    for t, row in zip(WAYPOINTS.times, WAYPOINTS.values, strict=True):
        np.testing.assert_allclose(WAYPOINTS.q(t), row, atol=1e-12)
    # clamped: zero velocity at both ends, held outside the table
    np.testing.assert_allclose(WAYPOINTS.q_dot(0.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(WAYPOINTS.q_dot(4.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(WAYPOINTS.q(-1.0), WAYPOINTS.values[0])
    np.testing.assert_allclose(WAYPOINTS.q(9.0), WAYPOINTS.values[-1])
    assert WAYPOINTS.q_dot(9.0) == (0.0, 0.0, 0.0) and WAYPOINTS.q_ddot(-1.0) == (0.0, 0.0, 0.0)
    # C2 at the inner knots: velocity and acceleration continuous
    e = 1e-9
    for t in WAYPOINTS.times[1:-1]:
        np.testing.assert_allclose(WAYPOINTS.q_dot(t - e), WAYPOINTS.q_dot(t + e), atol=1e-6)
        np.testing.assert_allclose(WAYPOINTS.q_ddot(t - e), WAYPOINTS.q_ddot(t + e), atol=1e-6)
    # a real motion, not a constant
    assert np.max(np.abs(WAYPOINTS.q_dot(1.7))) > 0.1


def test_waypoints_reject_bad_tables():
    with pytest.raises(ValueError, match="increasing"):
        WaypointLinks(np.array([0.0, 0.0]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=">= 2"):
        WaypointLinks(np.array([0.0]), np.zeros((1, 3)))
