"""A campaign's ``summary.json`` and PNG maps (RMS e_w and flags over 2-D slices).

``summary.json``: the request, the definitions of chatter / unstable / pass, counts per
controller, the fractions of variants within the tracking bound and passing, RMS e_w
quantiles, the worst variants of each controller with their truth, the sensitivity ranking
(:func:`sensitivity`: Spearman's rank correlation of each varied dimension with log RMS e_w)
and where the failures lie (:func:`failure_regions`), the sign conventions, wall time.

Every count of a run's outcome comes from :func:`outcome` (one outcome per run, the worst:
unstable, then chatter, then over the bound, else pass): the summary's ``outcomes``, the
printed table and the maps' legends are the same numbers. ``flagged`` counts the two flags
of :mod:`hil.sim.campaign_metrics` as set (a chattering run can also be unstable).

Maps (matplotlib, Agg): one PNG per pair of the three most influential varied dimensions
(:func:`influential`; with ``--grid`` the grid's pair), ``map_<a>__<b>.png``, one column per
controller (ARC beside DRC beside PI): the top row colours
each variant by log10 RMS e_w on one colour scale (the bound marked on the colour bar), the
bottom row shows its outcome (pass, over the bound shaded by its RMS, chatter, unstable:
so a controller that fails everywhere still shows where it fails worst). With ``--grid`` the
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


#: what each dimension's sign and scale mean (the maps' legend and summary.json)
CONVENTIONS = {
    "payload_1000kg": "true payload m_L [1000 kg], >= 0",
    "beta_e_scale": "true bulk modulus / the plant's nominal (params.toml); 1 = nominal",
    "slope_deg": ("ground slope alpha of Table 2's T_g = {...} g sin(alpha): > 0 pushes the "
                  "swing towards +omega at theta = 0 (the command's direction)"),
    "inertia_scale": "every I_c and I_cb coefficient / the machine file's; 1 = nominal",
    "sigma_omega": "white-noise std on the measured omega [rad/s], >= 0",
    "sigma_p_bar": "white-noise std on p1, p2, Ps [bar], >= 0",
    "delay_ms": "sample-to-valve delay [ms], >= 0 (whole plant steps)",
    "rms_e_w": "e_w = omega_d - omega [rad/s]; RMS over the whole run",
}
#: the outcomes of a run, worst first (:func:`outcome`)
OUTCOMES = ("unstable", "chatter", "over_bound", "pass")
#: fewest finite runs for a rank correlation
MIN_RANKED = 3
#: below this |rank correlation| with the failure, no dimension is named as its cause
WEAK_RHO = 0.2


def passes(r: dict[str, Any], bound: float) -> bool:
    return bool(r["rms_e_w"] <= bound and not r["chatter"] and not r["unstable"])


def outcome(r: dict[str, Any], bound: float) -> str:
    """The run's one outcome, the worst that applies: ``unstable``, ``chatter``,
    ``over_bound`` (RMS e_w above the bound, or not finite) or ``pass``."""
    if r["unstable"]:
        return "unstable"
    if r["chatter"]:
        return "chatter"
    if not r["rms_e_w"] <= bound:
        return "over_bound"
    return "pass"


def outcome_counts(rows: Sequence[dict[str, Any]], bound: float) -> dict[str, int]:
    """How many of ``rows`` have each outcome (:data:`OUTCOMES`; they add up to the rows)."""
    counts = dict.fromkeys(OUTCOMES, 0)
    for r in rows:
        counts[outcome(r, bound)] += 1
    return counts


def _avg_rank(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 of ``x``, ties sharing their mean rank (Spearman's convention)."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.shape[0])
    ranks[order] = np.arange(x.shape[0], dtype=float)
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]  # type: ignore[no-any-return]


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rank correlation of ``x`` and ``y`` (None when either is constant)."""
    rx, ry = _avg_rank(x), _avg_rank(y)
    if np.std(rx) == 0 or np.std(ry) == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def _log_rms(rs: Sequence[dict[str, Any]]) -> np.ndarray:
    """log10 RMS e_w per run; a non-finite RMS (a run that diverged) ranks above all."""
    rms = np.array([r["rms_e_w"] for r in rs], dtype=float)
    ok = np.isfinite(rms) & (rms > 0)
    out = np.full(rms.shape, np.inf)
    out[ok] = np.log10(rms[ok])
    out[np.isfinite(rms) & (rms <= 0)] = -np.inf
    return out


def _varied(spec: CampaignSpec) -> list[str]:
    return [d for d in DIMENSIONS if d in spec.ranges and spec.ranges[d][0] != spec.ranges[d][1]]


def sensitivity(rows: Sequence[dict[str, Any]], spec: CampaignSpec, controller: str
                ) -> list[dict[str, Any]]:
    """The varied dimensions of ``controller``'s runs, most influential first: Spearman's
    rank correlation ``rho`` of the dimension with log10 RMS e_w (> 0: a larger value, a
    larger error; a diverged run ranks as the largest error)."""
    rs = [r for r in rows if r["controller"] == controller]
    if len(rs) < MIN_RANKED:
        return []
    z = _log_rms(rs)
    out = []
    for d in _varied(spec):
        rho = spearman(np.array([r[d] for r in rs], dtype=float), z)
        if rho is not None:
            out.append({"dimension": d, "rho": rho})
    return sorted(out, key=lambda e: -abs(e["rho"]))


def _best_split(x: np.ndarray, fail: np.ndarray, above: bool) -> float:
    """The threshold among the failing runs' values that tells failing from passing runs best
    (largest share of failures beyond it minus share of the other runs beyond it)."""
    n_fail, n_ok = int(fail.sum()), int((~fail).sum())
    best_t, best_j = float(x[fail][0]), -math.inf
    for t in np.unique(x[fail]):
        beyond = x >= t if above else x <= t
        j = (beyond & fail).sum() / n_fail - (beyond & ~fail).sum() / max(n_ok, 1)
        if j > best_j:
            best_t, best_j = float(t), float(j)
    return best_t


def failure_regions(rows: Sequence[dict[str, Any]], spec: CampaignSpec, controller: str
                    ) -> list[dict[str, Any]]:
    """Where ``controller``'s failures lie: for the chattering or unstable runs, and for the
    runs over the bound, the varied dimension that tells them best from the others (the
    largest |rank correlation| with the failure), its direction, the threshold that separates
    them best (:func:`_best_split`) with the failure rate on each side of it, and the value
    beyond which every failure lies; ``text`` says it in one line. Below
    :data:`WEAK_RHO` no dimension is named as the cause."""
    rs = [r for r in rows if r["controller"] == controller]
    kinds = (("chatter/unstable", ("chatter", "unstable")), ("over bound", ("over_bound",)))
    out: list[dict[str, Any]] = []
    for label, which in kinds:
        fail = np.array([outcome(r, spec.bound) in which for r in rs], dtype=bool)
        n = int(fail.sum())
        if n == 0:
            continue
        entry: dict[str, Any] = {"outcome": label, "runs": n, "of": len(rs)}
        best: tuple[float, str] | None = None
        if 0 < n < len(rs):
            for d in _varied(spec):
                rho = spearman(np.array([r[d] for r in rs], dtype=float), fail.astype(float))
                if rho is not None and (best is None or abs(rho) > abs(best[0])):
                    best = (rho, d)
        if best is None:
            entry["text"] = (f"{label}: {n} of {len(rs)} runs"
                             + (", everywhere in the box" if n == len(rs) else ""))
            out.append(entry)
            continue
        rho, d = best
        if abs(rho) < WEAK_RHO:
            entry.update(dimension=None, rho=rho)
            entry["text"] = (f"{label}: {n} of {len(rs)} runs, spread over the box (no "
                             f"dimension tells them apart: the largest rank correlation is "
                             f"{d} {rho:+.2f})")
            out.append(entry)
            continue
        x = np.array([r[d] for r in rs], dtype=float)
        above = rho > 0
        t = _best_split(x, fail, above)
        beyond = x >= t if above else x <= t
        k = int((beyond & fail).sum())
        rate_in = k / int(beyond.sum())
        rate_out = int((fail & ~beyond).sum()) / max(int((~beyond).sum()), 1)
        edge = float(x[fail].min() if above else x[fail].max())
        op, other = (">=", "below") if above else ("<=", "above")
        unit = DIMENSIONS[d].unit
        entry.update(dimension=d, rho=rho, direction="above" if above else "below",
                     threshold=t, failures_beyond=k, fail_rate_beyond=rate_in,
                     fail_rate_other_side=rate_out, all_beyond=edge)
        where = ("all" if k == n else f"{k}") + f" at {d} {op} {t:.3g} {unit}"
        entry["text"] = (f"{label}: {n} of {len(rs)} runs, {where} ({rate_in:.0%} of the runs "
                         f"there fail, {rate_out:.0%} {other}; rank correlation {rho:+.2f})")
        out.append(entry)
    return out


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
        outcomes = outcome_counts(rs, bound)
        ok = outcomes["pass"]
        worst = sorted(rs, key=lambda r: (-r["rms_e_w"] if math.isfinite(r["rms_e_w"])
                                          else -math.inf))[:WORST]
        per[c] = {
            "runs": n, "within_bound": within, "pass": ok, "outcomes": outcomes,
            "flagged": {"chatter": sum(1 for r in rs if r["chatter"]),
                        "unstable": sum(1 for r in rs if r["unstable"])},
            "within_bound_fraction": within / n if n else None,
            "pass_fraction": ok / n if n else None,
            "rms_e_w": ({"median": float(np.nanmedian(rms)),
                         "p90": float(np.nanpercentile(rms, 90)),
                         "max": float(np.nanmax(rms))} if n and np.any(np.isfinite(rms))
                        else None),
            "worst_variants": [{"variant": r["variant"], "rms_e_w": r["rms_e_w"],
                                "max_abs_e_w": r["max_abs_e_w"], "chatter": r["chatter"],
                                "unstable": r["unstable"],
                                **{d: r[d] for d in varied}} for r in worst],
            "sensitivity": sensitivity(rs, spec, c),
            "failure_regions": failure_regions(rs, spec, c),
        }
    return json_safe({  # type: ignore[no-any-return]
        "version": version(),
        "complete": complete,
        "campaign": {**spec.to_doc(), "variants": len(ctx.variants),
                     "varied": varied, "nominal": ctx.nominal},
        "bound_rms_e_w": bound,
        "definitions": {**DEFINITIONS,
                        "outcomes": "one per run, the worst that applies: " + ", ".join(OUTCOMES),
                        "sensitivity": ("Spearman's rank correlation of each varied dimension "
                                        "with log10 RMS e_w per controller, largest |rho| "
                                        "first (> 0: a larger value, a larger error)")},
        "conventions": {d: CONVENTIONS[d] for d in (*varied, "rms_e_w")},
        "counts": {"variants": len(ctx.variants), "rows": len(rows),
                   "rows_expected": len(ctx.variants) * len(spec.controllers),
                   "ran_now": ran, "found_finished": skipped},
        "controllers": per,
        "pass_fraction": {c: per[c]["pass_fraction"] for c in spec.controllers},
        "within_bound_fraction": {c: per[c]["within_bound_fraction"]
                                  for c in spec.controllers},
        "wall_seconds": wall_s,
    })


def influential(rows: Sequence[dict[str, Any]], spec: CampaignSpec) -> list[str]:
    """The varied dimensions, most influential first: by the largest |rank correlation|
    between a dimension and log RMS e_w over the controllers (:func:`sensitivity`, the
    ranking summary.json and the printout give)."""
    varied = _varied(spec)
    score = dict.fromkeys(varied, 0.0)
    for c in spec.controllers:
        for e in sensitivity(rows, spec, c):
            score[e["dimension"]] = max(score[e["dimension"]], abs(e["rho"]))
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
        fig.subplots_adjust(left=0.7 / width, right=right - 0.02, bottom=0.12, top=0.9,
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
            kinds = np.array([outcome(r, spec.bound) for r in rs])
            counts = outcome_counts(rs, spec.bound)
            over = kinds == "over_bound"
            if np.any(over):  # shaded by RMS: a controller failing everywhere still shows
                zo = z[over]  # where it fails worst
                zo = np.where(np.isfinite(zo), zo, np.nanmax(z) if np.any(np.isfinite(z))
                              else 0.0)
                ax2.scatter(x[over], y[over], s=16, c=zo, cmap="Oranges",
                            vmin=float(np.min(zo)) - 0.3 * float(np.ptp(zo)) - 1e-9,
                            vmax=float(np.max(zo)), marker="o",
                            label=f"over bound ({counts['over_bound']}; darker: larger RMS)")
            for kind, style, label in (("pass", dict(c="tab:green", marker="o"), "pass"),
                                       ("chatter", dict(c="tab:red", marker="^"), "chatter"),
                                       ("unstable", dict(c="black", marker="x"), "unstable")):
                mask = kinds == kind
                if np.any(mask):
                    ax2.scatter(x[mask], y[mask], s=16, label=f"{label} ({counts[kind]})",
                                **style)  # type: ignore[arg-type]
            n = len(rs)
            ax2.set_title(f"{c.upper()}: pass {counts['pass']}/{n} "
                          f"({counts['pass'] / max(n, 1):.0%})")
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
        fig.text(0.7 / width, 0.005, f"{a}: {CONVENTIONS[a]}\n{b}: {CONVENTIONS[b]}",
                 fontsize=7, va="bottom")
        path = out_dir / f"map_{a}__{b}.png"
        with atomic_write(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=90)
        files.append(path)
    return files


#: the printed table's columns (:func:`table_rows`)
TABLE_COLUMNS = ("controller", "runs", "within bound", "pass", "over bound", "chatter",
                 "unstable", "median RMS", "max RMS")


def table_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """The printed table, one row per controller, from ``summary.json``'s document (the
    outcome counts the maps' legends show)."""
    rows = []
    for c, s in summary["controllers"].items():
        q = s["rms_e_w"] or {}
        o = s["outcomes"]
        rows.append([c, s["runs"], s["within_bound_fraction"], s["pass_fraction"],
                     o["over_bound"], o["chatter"], o["unstable"],
                     q.get("median", float("nan")), q.get("max", float("nan"))])
    return rows


def ranking_lines(summary: dict[str, Any]) -> list[str]:
    """The sensitivity ranking and the failure regions of each controller, one line each."""
    lines = []
    for c, s in summary["controllers"].items():
        ranked = ", ".join(f"{e['dimension']} {e['rho']:+.2f}" for e in s["sensitivity"])
        lines.append(f"{c.upper()} sensitivity (Spearman rho with log RMS e_w): "
                     f"{ranked or 'none (fewer than 3 runs or nothing varied)'}")
        lines.extend(f"  {e['text']}" for e in s["failure_regions"])
    return lines


def write_report(rows: Sequence[dict[str, Any]], spec: CampaignSpec, ctx: Context,
                 out_dir: Path, wall_s: float, complete: bool, ran: int, skipped: int,
                 maps: bool = True) -> list[Path]:
    """``summary.json`` and (``maps``) the maps into ``out_dir``; returns their paths."""
    doc = summarize(rows, spec, ctx, wall_s, complete, ran, skipped)
    path = atomic_text(out_dir / "summary.json", json.dumps(doc, indent=2) + "\n")
    return [path, *(plot_maps(rows, spec, out_dir) if maps else [])]
