"""A campaign row's metrics: the chatter and unstable flags follow their definitions."""

from __future__ import annotations

import math

import numpy as np

from hil.sim.campaign_metrics import large_reversals, run_metrics


def test_flags_follow_their_definitions() -> None:
    n = 201
    calm = run_metrics(np.full(n, 1e-4), np.full(n, 100.0), np.full(n, 50.0),
                       np.full(n, 0.1), 0.0, 1.0)
    assert not calm["chatter"] and not calm["unstable"] and calm["spool_sign_changes"] == 0
    bang = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # full reversal every period
    ch = run_metrics(np.full(n, 1e-3), np.full(n, 100.0), np.full(n, 50.0), bang, 0.0, 1.0)
    assert ch["chatter"] and ch["spool_sign_changes"] == n - 1
    assert ch["spool_saturated_fraction"] == 1.0
    dither = np.where(np.arange(n) % 2 == 0, 0.01, -0.01)  # small noise-driven dither
    assert not run_metrics(np.zeros(n), np.ones(n), np.ones(n), dither, 0.0, 1.0)["chatter"]
    # a rate-limited limit cycle (the command limits allow only a small step per period):
    # 5 Hz, peak 0.6, so 10 large reversals in 1 s
    slow = 0.6 * np.sin(2 * np.pi * 5.0 * np.arange(n) * 0.005)
    assert large_reversals(slow) == 9
    assert run_metrics(np.zeros(n), np.ones(n), np.ones(n), slow, 0.0, 1.0)["chatter"]
    assert not run_metrics(np.zeros(n), np.ones(n), np.ones(n), 0.2 * np.sign(slow), 0.0,
                           1.0)["chatter"]  # reversals, but below the peak of a large one
    e = np.full(n, 1e-3)
    e[50] = 0.3
    assert run_metrics(e, np.ones(n), np.ones(n), np.zeros(n), 0.0, 1.0)["unstable"]
    assert run_metrics(np.zeros(n), np.ones(n), np.ones(n), np.zeros(n), 0.1, 1.0)["unstable"]
    p = np.ones(n)
    p[3] = math.nan
    assert run_metrics(np.zeros(n), p, np.ones(n), np.zeros(n), 0.0, 1.0)["unstable"]
