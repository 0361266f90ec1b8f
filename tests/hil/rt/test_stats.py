"""hil.rt.stats: bounded-memory percentiles agree with numpy's to a bin width."""

from __future__ import annotations

import numpy as np

from hil.common.logs import RateLimited
from hil.rt.stats import Histogram, Ring


def test_histogram_percentiles_match_numpy() -> None:
    rng = np.random.default_rng(1)
    x = rng.lognormal(mean=np.log(2e-4), sigma=1.0, size=50_000)
    h = Histogram()
    h.extend(x.tolist())
    for q in (1, 50, 90, 99, 99.9):
        assert abs(h.percentile(q) / np.percentile(x, q) - 1.0) < 0.015, q
    assert h.percentile(0) == x.min() and h.percentile(100) == x.max()
    assert h.count == x.size and abs(h.mean - x.mean()) < 1e-12
    assert len(h._counts) < 2000  # fixed size whatever the run length


def test_ring_keeps_the_newest() -> None:
    r = Ring(3)
    for v in range(5):
        r.add(float(v))
    assert r.values() == [2.0, 3.0, 4.0]


def test_rate_limited_warning_counts_what_it_held_back(caplog) -> None:
    import logging

    now = [0.0]
    rl = RateLimited(logging.getLogger("t"), period_s=1.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING):
        for _ in range(200):
            rl.warning("send", "send failed")
            now[0] += 0.005
        rl.warning("send", "send failed")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2
    assert lines[1] == "send failed (199 more like it in the last 1.0 s)"
