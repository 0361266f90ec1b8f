"""A campaign's ``summary.json`` and PNG maps (RMS e_w and flags over 2-D slices).

``summary.json``: the request, the definitions of chatter / unstable / pass, counts per
controller, the fractions of variants within the tracking bound and passing, RMS e_w
quantiles, the worst variants of each controller with their truth, wall time.

Maps (matplotlib, Agg): one PNG per pair of the three most influential varied dimensions
(:func:`influential`; with ``--grid`` the grid's pair), ``map_<a>__<b>.png``, one column per
controller (ARC beside DRC beside PI): the top row colours
each variant by log10 RMS e_w on one colour scale (the bound marked on the colour bar), the
bottom row shows its flags (pass, over the bound, chatter, unstable). With ``--grid`` the
map is the 2-D slice itself (an image); for Latin-hypercube samples it is the projection of
all variants onto the pair (the other dimensions vary within each point's neighbourhood).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil import version
from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, atomic_write
from hil.sim.campaign_metrics import (
    CHATTER_PEAK,
    CHATTER_REVERSALS_PER_S,
    UNSTABLE_MAX_E_W,
    UNSTABLE_RELIEF_FRACTION,
)
from hil.sim.campaign_spec import DIMENSIONS, CampaignSpec
from hil.sim.campaign_variants import Context

#: most map files one campaign writes (pairs of the three most influential dimensions)
MAX_MAPS = 3
#: worst variants listed per controller
WORST = 5

DEFINITIONS = {
    "chatter": (f"the spool command u reverses between large half-waves at least "
                f"{CHATTER_REVERSALS_PER_S:g} times per second on average (half-wave: a run of "
                f"one sign of u, |u| <= 1e-9 having none; large: its peak |u| >= "
                f"{CHATTER_PEAK:g})"),
    "unstable": (f"a non-finite e_w, p1, p2 or u, or max |e_w| >= {UNSTABLE_MAX_E_W:g} rad/s, "
                 f"or a line relief valve open for >= {UNSTABLE_RELIEF_FRACTION:.0%} of the run"),
    "within_bound": "RMS e_w <= bound [rad/s] over the whole run",
    "pass": "within the bound, no chatter, not unstable",
}


def passes(r: dict[str, Any], bound: float) -> bool:
    return bool(r["rms_e_w"] <= bound and not r["chatter"] and not r["unstable"])


def summarize(rows: Sequence[dict[str, Any]], spec: CampaignSpec, ctx: Context, wall_s: float,
              complete: bool, ran: int, skipped: int) -> dict[str, Any]:
    """The summary document (see the module doc)."""
    bound = spec.bound
    varied = [d for d in DIMENSIONS if d in spec.ranges]
    per: dict[str, Any] = {}
    for c in spec.controllers:
        rs = [r for r in rows if r["controller"] == c]
        rms = np.array([r["rms_e_w"] for r in rs], dtype=float)
        n = len(rs)
        within = sum(1 for r in rs if r["rms_e_w"] <= bound)
        chatter = sum(1 for r in rs if r["chatter"])
        unstable = sum(1 for r in rs if r["unstable"])
        ok = sum(1 for r in rs if passes(r, bound))
        worst = sorted(rs, key=lambda r: (-r["rms_e_w"] if math.isfinite(r["rms_e_w"])
                                          else -math.inf))[:WORST]
        per[c] = {
            "runs": n, "within_bound": within, "chatter": chatter, "unstable": unstable,
            "pass": ok, "within_bound_fraction": within / n if n else None,
            "pass_fraction": ok / n if n else None,
            "rms_e_w": ({"median": float(np.nanmedian(rms)),
                         "p90": float(np.nanpercentile(rms, 90)),
                         "max": float(np.nanmax(rms))} if n and np.any(np.isfinite(rms))
                        else None),
            "worst_variants": [{"variant": r["variant"], "rms_e_w": r["rms_e_w"],
                                "max_abs_e_w": r["max_abs_e_w"], "chatter": r["chatter"],
                                "unstable": r["unstable"],
                                **{d: r[d] for d in varied}} for r in worst],
        }
    return json_safe({  # type: ignore[no-any-return]
        "version": version(),
        "complete": complete,
        "campaign": {**spec.to_doc(), "variants": len(ctx.variants),
                     "varied": varied, "nominal": ctx.nominal},
        "bound_rms_e_w": bound,
        "definitions": DEFINITIONS,
        "counts": {"variants": len(ctx.variants), "rows": len(rows),
                   "rows_expected": len(ctx.variants) * len(spec.controllers),
                   "ran_now": ran, "found_finished": skipped},
        "controllers": per,
        "pass_fraction": {c: per[c]["pass_fraction"] for c in spec.controllers},
        "within_bound_fraction": {c: per[c]["within_bound_fraction"]
                                  for c in spec.controllers},
        "wall_seconds": wall_s,
    })


def _rank(x: np.ndarray) -> np.ndarray:
    r = np.empty(x.shape[0])
    r[np.argsort(x, kind="stable")] = np.arange(x.shape[0])
    return r


def influential(rows: Sequence[dict[str, Any]], spec: CampaignSpec) -> list[str]:
    """The varied dimensions, most influential first: by the largest |rank correlation|
    between a dimension and log RMS e_w over the controllers."""
    varied = [d for d in DIMENSIONS if d in spec.ranges
              and spec.ranges[d][0] != spec.ranges[d][1]]
    score = dict.fromkeys(varied, 0.0)
    for c in spec.controllers:
        rs = [r for r in rows if r["controller"] == c and math.isfinite(r["rms_e_w"])]
        if len(rs) < 3:
            continue
        z = _rank(np.array([r["rms_e_w"] for r in rs]))
        for d in varied:
            x = _rank(np.array([r[d] for r in rs], dtype=float))
            if np.std(x) > 0 and np.std(z) > 0:
                score[d] = max(score[d], abs(float(np.corrcoef(x, z)[0, 1])))
    return sorted(varied, key=lambda d: -score[d])


def _pairs(rows: Sequence[dict[str, Any]], spec: CampaignSpec) -> list[tuple[str, str]]:
    if spec.grid is not None:
        return [(spec.grid[0], spec.grid[1])]
    top = influential(rows, spec)[:3]
    return list(itertools.combinations(top, 2))[:MAX_MAPS]


def plot_maps(rows: Sequence[dict[str, Any]], spec: CampaignSpec, out_dir: Path
              ) -> list[Path]:
    """The PNG maps (see the module doc); none when fewer than two dimensions vary."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    if not rows:
        return []
    rms_all = np.array([r["rms_e_w"] for r in rows], dtype=float)
    finite = rms_all[np.isfinite(rms_all) & (rms_all > 0)]
    lo = math.log10(min(float(finite.min()), spec.bound)) if finite.size else -5.0
    hi = math.log10(max(float(finite.max()), spec.bound)) if finite.size else -2.0
    norm = Normalize(vmin=lo, vmax=max(hi, lo + 0.1))
    files = []
    for a, b in _pairs(rows, spec):
        ctrls = list(spec.controllers)
        width = 3.6 * len(ctrls) + 1.4
        fig = Figure(figsize=(width, 6.8))
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, len(ctrls), squeeze=False, sharex=True, sharey=True)
        right = 1.0 - 1.1 / width
        fig.subplots_adjust(left=0.7 / width, right=right - 0.02, bottom=0.08, top=0.9,
                            wspace=0.12, hspace=0.22)
        image = None
        for j, c in enumerate(ctrls):
            rs = [r for r in rows if r["controller"] == c]
            x = np.array([r[a] for r in rs], dtype=float)
            y = np.array([r[b] for r in rs], dtype=float)
            rms = np.array([r["rms_e_w"] for r in rs], dtype=float)
            z = np.log10(np.where(np.isfinite(rms) & (rms > 0), rms, np.nan))
            ax = axes[0, j]
            if spec.grid is not None and (a, b) == tuple(spec.grid):
                xs, ys = np.unique(x), np.unique(y)
                zz = np.full((ys.size, xs.size), np.nan)
                for xi, yi, zi in zip(x, y, z, strict=True):
                    zz[np.searchsorted(ys, yi), np.searchsorted(xs, xi)] = zi
                image = ax.pcolormesh(xs, ys, zz, norm=norm, cmap="viridis", shading="nearest")
            else:
                image = ax.scatter(x, y, c=z, norm=norm, cmap="viridis", s=14,
                                   edgecolors="none")
            ax.set_title(f"{c.upper()}: log10 RMS e_w")
            ax2 = axes[1, j]
            ok = np.array([passes(r, spec.bound) for r in rs], dtype=bool)
            over = np.array([r["rms_e_w"] > spec.bound and not r["chatter"]
                             and not r["unstable"] for r in rs], dtype=bool)
            ch = np.array([bool(r["chatter"]) and not r["unstable"] for r in rs], dtype=bool)
            un = np.array([bool(r["unstable"]) for r in rs], dtype=bool)
            for mask, style, label in ((ok, dict(c="tab:green", marker="o"), "pass"),
                                       (over, dict(c="tab:orange", marker="o"), "over bound"),
                                       (ch, dict(c="tab:red", marker="^"), "chatter"),
                                       (un, dict(c="black", marker="x"), "unstable")):
                if np.any(mask):
                    ax2.scatter(x[mask], y[mask], s=16, label=f"{label} ({mask.sum()})",
                                **style)  # type: ignore[arg-type]
            n = len(rs)
            ax2.set_title(f"{c.upper()}: pass {ok.sum()}/{n} ({ok.sum() / max(n, 1):.0%})")
            ax2.legend(loc="best", fontsize=7)
            for axx in (ax, ax2):
                axx.grid(True, alpha=0.3)
            ax2.set_xlabel(f"{a} [{DIMENSIONS[a].unit}]")
        for i in range(2):
            axes[i, 0].set_ylabel(f"{b} [{DIMENSIONS[b].unit}]")
        if image is not None:
            cax = fig.add_axes((right + 0.005, 0.53, 0.012, 0.37))
            cb = fig.colorbar(image, cax=cax)
            cb.set_label("log10 RMS e_w [rad/s]")
            cb.ax.axhline(math.log10(spec.bound), color="red", lw=2)
        kind = "slice" if spec.grid is not None and (a, b) == tuple(spec.grid) else \
            f"projection of {len(rows) // max(len(ctrls), 1)} variants"
        fig.suptitle(f"campaign on {spec.scenario}: {b} over {a} ({kind}; bound "
                     f"{spec.bound:g} rad/s, red line)")
        path = out_dir / f"map_{a}__{b}.png"
        with atomic_write(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=90)
        files.append(path)
    return files


def write_report(rows: Sequence[dict[str, Any]], spec: CampaignSpec, ctx: Context,
                 out_dir: Path, wall_s: float, complete: bool, ran: int, skipped: int,
                 maps: bool = True) -> list[Path]:
    """``summary.json`` and (``maps``) the maps into ``out_dir``; returns their paths."""
    doc = summarize(rows, spec, ctx, wall_s, complete, ran, skipped)
    path = atomic_text(out_dir / "summary.json", json.dumps(doc, indent=2) + "\n")
    return [path, *(plot_maps(rows, spec, out_dir) if maps else [])]
