"""The paper's figures as PNG files, from the columns of one run (batch simulation or recording).

Used by ``hil simulate`` / ``hil compare`` (columns of ``timeseries.csv``) and by
``hil telemetry plot`` (columns of a JSON Lines recording), so both give the same figures:

- ``velocity.png``: ω_input, ω_d and ω against t [rad/s] (paper Fig. 3);
- ``pressures.png``: p1, p2 against t [bar] with the line relief setting (paper Fig. 4);
- ``tracking_error.png``: e_ω = ω − ω_d against t [rad/s] (paper Figs. 5/6), with the
  run's bounds (:mod:`hil.runs.verdict`) as ± lines when given;
- :func:`plot_error_overlay`: e_ω of several controllers on one axis (paper Figs. 5 and 6).

Column names: ``t`` [s], ``omega_input``, ``omega_d``, ``omega``, ``e_w`` [rad/s], ``p1``,
``p2`` [bar]. Any column may be missing or contain NaN (e.g. a SAFE stretch of a recording):
its line is left out, and a figure with no line at all is not written.
Matplotlib runs on the non-interactive Agg backend (no display needed).
"""

from __future__ import annotations

import io
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from hil.common.outputs import atomic_write

#: figure size [inch] and resolution [dots per inch] of every PNG
FIG_SIZE_IN = (8.0, 4.5)
FIG_DPI = 120
#: fixed margins of the run figures (fractions of FIG_SIZE_IN): room for a title, the x label,
#: the y label and tick labels up to "-0.0000" wide. Fixed instead of ``tight_layout``, which
#: lays the text out once more per figure: ~40 % of a figure's time (0.54 -> 0.33 s for the
#: three of ``plot_run``, measured; ``hil simulate`` waits for them)
FIG_MARGINS = {"left": 0.115, "right": 0.975, "bottom": 0.115, "top": 0.92}
#: the figures of plot_run, in the order it draws them (file stems)
RUN_FIGURES = ("velocity", "pressures", "tracking_error")
#: a line of more samples than twice this is drawn as its min/max band over this many bins
#: (about two per pixel column of the 960 px figure), so no peak is hidden and a long run
#: costs what a short one does. Drawn as a line, the dense zigzag of a long run cost Agg
#: ~70 MB per figure that the process never got back (a 1-hour run ended 90 MB above a
#: 1-minute one, benchmarks/bench_memory.py); a band is a polygon with two smooth edges.
PLOT_BINS = 2000


def envelope(t: np.ndarray, y: np.ndarray, bins: int = PLOT_BINS
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_bin, y_min, y_max)``: the minimum and maximum of ``y`` in each of ``bins``
    equal runs of samples, at the run's first time (NaN ignored; an all-NaN run is NaN, a
    gap)."""
    starts = np.linspace(0, t.size, bins + 1).astype(np.intp)[:-1]
    with np.errstate(invalid="ignore"):
        return t[starts], np.fmin.reduceat(y, starts), np.fmax.reduceat(y, starts)


def _draw(ax: Any, t: np.ndarray, y: np.ndarray, label: str, style: dict) -> None:
    """``y`` over ``t`` as a line, or as its min/max band when it is long (:data:`PLOT_BINS`)."""
    if t.size <= 2 * PLOT_BINS:
        ax.plot(t, y, label=label, **style)
        return
    tb, lo, hi = envelope(t, y)
    (edge,) = ax.plot(tb, hi, label=label, **style)
    color = edge.get_color()
    ax.plot(tb, lo, **{**style, "color": color})
    ax.fill_between(tb, lo, hi, color=color, alpha=0.3, linewidth=0)


def default_relief_bar() -> float | None:
    """The plant's line relief cracking pressure [bar] from plant_emulator/params.toml."""
    try:
        from plant_emulator.params import load_plant_params

        return float(load_plant_params().p_relief)
    except Exception:  # noqa: BLE001 - the figure is still useful without the line
        return None


def _series(cols: Mapping[str, np.ndarray], name: str, n: int) -> np.ndarray | None:
    """Column ``name`` as a float array of length ``n`` or None if absent or all NaN."""
    if name not in cols:
        return None
    y = np.asarray(cols[name], dtype=float).ravel()
    if y.size != n or not np.any(np.isfinite(y)):
        return None
    return y


def _time(cols: Mapping[str, np.ndarray]) -> np.ndarray | None:
    if "t" not in cols:
        return None
    t = np.asarray(cols["t"], dtype=float).ravel()
    return t if t.size > 0 else None


def _label(fig: Any, ax: Any, ylabel: str, title: str, legend: bool) -> None:
    """Labels, grid, optional legend and the layout of a run figure."""
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc="best", fontsize="small")
    fig.subplots_adjust(**FIG_MARGINS)


def _finish(fig: Any, ax: Any, ylabel: str, title: str, out_path: Path, legend: bool) -> None:
    """:func:`_label`, then write ``out_path`` (the figure is closed by the caller)."""
    _label(fig, ax, ylabel, title, legend)
    save_png(fig, out_path)


def save_png(fig: Any, out_path: Path, dpi: int | None = None) -> Path:
    """``fig`` as a PNG at ``out_path``, written atomically (temporary name, then rename)."""
    with atomic_write(out_path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi or FIG_DPI)
    return out_path


def warm_up() -> None:
    """Draw one small figure with every kind of artist the run figures use into memory, so
    that the fonts, the text layout and the PNG writer are loaded (what makes a process's
    first figure ~0.1 s slower than the next; :mod:`hil.runs.plot_process` calls it while the
    run still goes)."""
    t = np.linspace(0.0, 1.0, 50)
    fig, ax = plt.subplots(figsize=FIG_SIZE_IN)
    try:
        ax.plot(t, t, label="ω − ω_d")
        ax.axhline(0.5, color="0.3", linestyle=":", linewidth=1.0, label="relief")
        ax.axvspan(0.2, 0.3, color="tab:purple", alpha=0.15, lw=0, label="faults")
        _label(fig, ax, "y", "warm-up", legend=True)
        fig.savefig(io.BytesIO(), format="png", dpi=FIG_DPI)
    finally:
        plt.close(fig)


def _figure(
    t: np.ndarray,
    lines: Sequence[tuple[np.ndarray, str, dict]],
    ylabel: str,
    title: str,
    out_path: Path,
    hlines: Sequence[tuple[float, str | None] | tuple[float, str | None, dict]] = (),
    spans: Sequence[tuple[float, float, str]] = (),
) -> Path:
    fig, ax = plt.subplots(figsize=FIG_SIZE_IN)
    try:
        t_end = float(t[-1]) if t.size else 0.0
        for k, (a, b, label) in enumerate(spans):  # faults: cause beside effect
            b = min(b, t_end)
            if b <= a:  # a one-sample fault: still visible
                b = a + max(t_end, 1.0) * 2e-3
            ax.axvspan(a, b, color="tab:purple", alpha=0.15, lw=0,
                       label="faults" if k == 0 else None)
            ax.annotate(label, (a, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                        rotation=90, va="top", ha="right", color="tab:purple")
        for y, label, style in lines:
            _draw(ax, t, y, label, style)
        for value, label, *style in hlines:
            ax.axhline(value, **{"color": "0.3", "linestyle": ":", "linewidth": 1.0,
                                 **(style[0] if style else {})}, label=label)
        _finish(fig, ax, ylabel, title, out_path, legend=True)
    finally:
        plt.close(fig)
    return out_path


def plot_run(
    cols: Mapping[str, np.ndarray],
    out_dir: Path,
    title: str = "",
    *,
    relief_bar: float | None = None,
    faults: Sequence[tuple[float, float, str]] = (),
    only: Collection[str] | None = None,
    e_w_bounds: Mapping[str, float] | None = None,
) -> list[Path]:
    """Write velocity.png, pressures.png and tracking_error.png into ``out_dir``.

    ``relief_bar`` is the relief line on the pressure figure [bar]; None reads the plant's
    setting (250 bar). ``faults``: ``(start_s, end_s, label)`` windows shaded on every
    figure. ``only``: the names of :data:`RUN_FIGURES` to draw (None: all). ``e_w_bounds``:
    the run's bounds on e_ω [rad/s] drawn as ± lines on the tracking error
    (:func:`error_bound_lines`; keys ``max_abs`` and ``rms``). Returns the paths written (a
    figure without any data is skipped).
    """
    want = set(RUN_FIGURES if only is None else only)
    out_dir = Path(out_dir)
    t = _time(cols)
    if t is None:
        return []
    n = t.size
    prefix = f"{title}: " if title else ""
    written: list[Path] = []

    vel = [
        (y, label, style)
        for name, label, style in (
            ("omega_input", "ω_input", {"color": "0.6", "linestyle": "--", "linewidth": 1.0}),
            ("omega_d", "ω_d", {"color": "tab:blue", "linewidth": 1.2}),
            ("omega", "ω", {"color": "tab:red", "linestyle": "-.", "linewidth": 1.0}),
        )
        if (y := _series(cols, name, n)) is not None
    ]
    if vel and "velocity" in want:
        written.append(_figure(t, vel, "swing velocity [rad/s]", prefix + "velocity (Fig. 3)",
                               out_dir / "velocity.png", spans=faults))

    pres = [
        (y, label, style)
        for name, label, style in (
            ("p1", "p1", {"color": "tab:blue", "linewidth": 1.0}),
            ("p2", "p2", {"color": "tab:orange", "linewidth": 1.0}),
        )
        if (y := _series(cols, name, n)) is not None
    ]
    if pres and "pressures" in want:
        relief = default_relief_bar() if relief_bar is None else relief_bar
        hl = [(relief, f"relief {relief:g} bar")] if relief is not None else []
        written.append(_figure(t, pres, "pressure [bar]", prefix + "working pressures (Fig. 4)",
                               out_dir / "pressures.png", hlines=hl, spans=faults))

    e_w = _series(cols, "e_w", n)
    if e_w is None:
        w, wd = _series(cols, "omega", n), _series(cols, "omega_d", n)
        e_w = None if w is None or wd is None else w - wd
    if e_w is not None and "tracking_error" in want:
        written.append(_figure(t, [(e_w, "e_ω = ω − ω_d", {"color": "tab:red", "linewidth": 1.0})],
                               "tracking error [rad/s]", prefix + "velocity tracking error",
                               out_dir / "tracking_error.png",
                               hlines=error_bound_lines(e_w_bounds), spans=faults))
    return written


#: line styles of the bounds on the tracking error: the bound on |e_ω| dashed, the RMS
#: bound dotted (both grey, behind the data's red)
BOUND_STYLES = {"max_abs": {"color": "0.25", "linestyle": "--"},
                "rms": {"color": "0.45", "linestyle": ":"}}


def error_bound_lines(bounds: Mapping[str, float] | None
                      ) -> list[tuple[float, str | None, dict]]:
    """The ± lines of the bounds on e_ω [rad/s] (``{"max_abs": b, "rms": r}``, either may be
    left out): ``(value, legend label or None, style)``, the label on the + line only."""
    lines: list[tuple[float, str | None, dict]] = []
    names = {"max_abs": "bound on |e_ω|", "rms": "RMS bound"}
    for key in ("max_abs", "rms"):
        b = (bounds or {}).get(key)
        if b is None or not np.isfinite(b):
            continue
        lines.append((float(b), f"{names[key]} ±{b:.2g} rad/s", BOUND_STYLES[key]))
        lines.append((-float(b), None, BOUND_STYLES[key]))
    return lines


def _overlay(ax: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
             e_w_bounds: Mapping[str, float] | None) -> int:
    """e_ω of ``runs`` on ``ax`` with the bounds' ± lines; returns the runs drawn."""
    drawn = 0
    for name, cols in runs.items():
        t = _time(cols)
        if t is None:
            continue
        y = _series(cols, "e_w", t.size)
        if y is None:
            continue
        _draw(ax, t, y, name, {"linewidth": 1.0})
        drawn += 1
    if drawn:
        for value, label, style in error_bound_lines(e_w_bounds):
            ax.axhline(value, **{"linewidth": 1.0, **style}, label=label)
    else:
        ax.text(0.5, 0.5, "no e_w data", ha="center", va="center", transform=ax.transAxes)
    return drawn


def plot_error_overlay(
    runs: Mapping[str, Mapping[str, np.ndarray]], out_path: Path, title: str,
    e_w_bounds: Mapping[str, float] | None = None,
) -> Path:
    """e_ω [rad/s] of several runs (e.g. ``{"ARC": cols, "DRC": cols, "PI": cols}``) on one axis.

    Runs without ``t`` or ``e_w`` are left out; the figure is written even if none is left
    (an empty axis says so). ``e_w_bounds``: the scenario's bounds drawn as ± lines
    (:func:`error_bound_lines`). Returns ``out_path``.
    """
    out_path = Path(out_path)
    fig, ax = plt.subplots(figsize=FIG_SIZE_IN)
    try:
        drawn = _overlay(ax, runs, e_w_bounds)
        _finish(fig, ax, "tracking error e_ω [rad/s]", title, out_path, legend=drawn > 0)
    finally:
        plt.close(fig)
    return out_path


def plot_error_panels(
    panels: Mapping[str, tuple[Mapping[str, Mapping[str, np.ndarray]], Mapping[str, float]]],
    out_path: Path, title: str,
) -> Path:
    """One figure of the whole comparison: a panel per scenario (``{scenario: (runs,
    e_w_bounds)}``, top to bottom), each with the e_ω [rad/s] of every row overlaid and the
    scenario's bounds (:func:`plot_error_overlay` per panel). Returns ``out_path``."""
    out_path = Path(out_path)
    n = max(len(panels), 1)
    fig, axes = plt.subplots(n, 1, figsize=(FIG_SIZE_IN[0], FIG_SIZE_IN[1] * (0.2 + 0.6 * n)),
                             sharex=True, squeeze=False)
    try:
        for ax, (name, (runs, bounds)) in zip(axes[:, 0], panels.items(), strict=False):
            if _overlay(ax, runs, bounds):
                ax.legend(loc="best", fontsize="x-small")
            ax.set_ylabel(f"e_ω [rad/s]\n{name}")
            ax.grid(True, alpha=0.3)
        axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(title)
        fig.tight_layout()  # one figure per command: the layout's cost does not matter here
        save_png(fig, out_path)
    finally:
        plt.close(fig)
    return out_path


def plot_replay(cols: Mapping[str, np.ndarray], out_path: Path, title: str) -> Path:
    """The currents of a replay (``hil replay``'s ``replay_delta.csv`` columns): above, the
    recorded (solid) and the replayed (dashed) current of each solenoid against t [mA];
    below, Δi = replayed − recorded [mA]. Returns ``out_path``."""
    t = np.asarray(cols["t_s"], dtype=float)
    fig, (top, low) = plt.subplots(2, 1, figsize=FIG_SIZE_IN, sharex=True,
                                   gridspec_kw={"height_ratios": (2, 1)})
    try:
        for s, color in (("i_a", "tab:blue"), ("i_b", "tab:orange")):
            _draw(top, t, np.asarray(cols[f"recorded_{s}_mA"]), f"{s} recorded",
                  {"color": color, "linewidth": 1.0})
            _draw(top, t, np.asarray(cols[f"replayed_{s}_mA"]), f"{s} replayed",
                  {"color": color, "linewidth": 1.0, "linestyle": "--"})
            _draw(low, t, np.asarray(cols[f"delta_{s}_mA"]), f"Δ{s}",
                  {"color": color, "linewidth": 1.0})
        top.set_ylabel("valve current [mA]")
        top.set_title(title)
        top.grid(True, alpha=0.3)
        top.legend(loc="best", fontsize="small", ncol=2)
        low.set_ylabel("Δi [mA]")
        low.set_xlabel("t [s]")
        low.grid(True, alpha=0.3)
        low.legend(loc="best", fontsize="small")
        fig.subplots_adjust(**{**FIG_MARGINS, "hspace": 0.1})
        save_png(fig, out_path)
    finally:
        plt.close(fig)
    return out_path
