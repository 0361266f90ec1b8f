"""A campaign row's metrics: the figures of :class:`hil.runs.collector.Metrics` (same
definitions, same arithmetic as ``hil simulate``) plus two flags (docs/campaign.md):

* ``chatter``: the spool command reverses with a large swing at least
  :data:`CHATTER_REVERSALS_PER_S` times per second on average: cut u (without its
  ``|u| <= 1e-9`` samples, as ``spool_sign_changes`` counts) into half-waves of one sign; a
  half-wave is large when its peak ``|u| >= CHATTER_PEAK`` (a quarter of the full opening);
  a *large reversal* is a sign change between two large half-waves (:func:`large_reversals`);
* ``unstable``: the loop did not stay bounded near the command: a non-finite e_w, p1, p2 or
  u, or ``max |e_w| >= UNSTABLE_MAX_E_W`` rad/s, or a line relief open for at least
  :data:`UNSTABLE_RELIEF_FRACTION` of the run.

Also the columns of a row (:data:`COLUMNS`: the variant, the controller, every dimension's
value and these metrics).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.runs.collector import Metrics
from hil.sim.campaign_spec import DIMENSIONS

#: chatter: large spool reversals per second of run, and the peak |u| of a large half-wave
CHATTER_REVERSALS_PER_S = 2.0
CHATTER_PEAK = 0.25
#: unstable: largest |e_w| [rad/s] (half the paper's 0.5 rad/s command) and relief-open share
UNSTABLE_MAX_E_W = 0.25
UNSTABLE_RELIEF_FRACTION = 0.1

#: results.parquet columns, in order
METRIC_COLUMNS = ("rms_e_w", "max_abs_e_w", "max_p1", "max_p2", "relief_open_s",
                  "spool_saturated_fraction", "spool_sign_changes", "chatter", "unstable",
                  "seconds")
COLUMNS: tuple[str, ...] = ("variant", "controller", *DIMENSIONS, *METRIC_COLUMNS)


def large_reversals(u: np.ndarray) -> int:
    """Sign changes of the spool command between two *large* half-waves: the series without
    its ``|u| <= 1e-9`` samples, cut where the sign changes; a half-wave is large when its
    peak ``|u| >= CHATTER_PEAK`` (so a large reversal swings at least ``2 CHATTER_PEAK``)."""
    nz = u[np.abs(u) > 1e-9]
    if nz.size < 2:
        return 0
    starts = np.concatenate(([0], np.flatnonzero(np.sign(nz[1:]) != np.sign(nz[:-1])) + 1))
    big = np.maximum.reduceat(np.abs(nz), starts) >= CHATTER_PEAK
    return int(np.count_nonzero(big[1:] & big[:-1]))


def run_metrics(e_w: np.ndarray, p1: np.ndarray, p2: np.ndarray, u: np.ndarray,
                relief_open_s: float, duration_s: float) -> dict[str, Any]:
    """The row's metrics from the per-period series (definitions: module doc; the shared
    ones computed by :class:`hil.runs.collector.Metrics`, as for ``hil simulate``)."""
    n = e_w.shape[0]
    finite = bool(np.all(np.isfinite(e_w)) and np.all(np.isfinite(p1))
                  and np.all(np.isfinite(p2)) and np.all(np.isfinite(u)))
    acc = Metrics()  # the shared figures, with the run collector's arithmetic
    acc.add_block(e_w, p1, p2, np.zeros(n), u, ())
    shared = acc.as_dict(relief_open_s)
    rms = float(shared["rms_e_w"])
    max_abs = float(shared["max_abs_e_w"]) if finite else math.nan
    chatter = bool(large_reversals(u) >= CHATTER_REVERSALS_PER_S * duration_s)
    unstable = bool(not finite or max_abs >= UNSTABLE_MAX_E_W
                    or relief_open_s >= UNSTABLE_RELIEF_FRACTION * duration_s)
    return {
        "rms_e_w": rms, "max_abs_e_w": max_abs,
        "max_p1": shared["max_p1"] if finite else math.nan,
        "max_p2": shared["max_p2"] if finite else math.nan,
        "relief_open_s": float(relief_open_s),
        "spool_saturated_fraction": shared["spool_saturated_fraction"],
        "spool_sign_changes": shared["spool_sign_changes"], "chatter": chatter,
        "unstable": unstable,
    }
