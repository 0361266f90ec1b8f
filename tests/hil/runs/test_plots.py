"""hil.runs.plots: the paper's figures from a run's columns (synthetic data, no simulation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def plots():
    """hil.runs.plots, imported by the worker that runs this module instead of at collection
    (matplotlib: about a second of CPU in every worker that collects it)."""
    from hil.runs import plots

    return plots


def _cols(n: int = 400) -> dict[str, np.ndarray]:
    t = np.arange(n) * 0.005
    omega_d = 0.5 * np.tanh(t)
    omega = omega_d + 1e-4 * np.sin(20 * t)
    return {
        "t": t,
        "omega_input": np.full(n, 0.5),
        "omega_d": omega_d,
        "omega": omega,
        "e_w": omega - omega_d,
        "p1": 100 + 50 * np.sin(t),
        "p2": 30 + 5 * np.cos(t),
    }


def _is_png(path: Path) -> bool:
    return path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


def test_plot_run_writes_three_pngs(plots, tmp_path: Path) -> None:
    paths = plots.plot_run(_cols(), tmp_path, title="ARC on synthetic", relief_bar=250.0)
    assert sorted(p.name for p in paths) == ["pressures.png", "tracking_error.png", "velocity.png"]
    assert all(_is_png(p) for p in paths)


def test_plot_run_default_relief_line_from_plant_params(plots, tmp_path: Path) -> None:
    from plant_emulator.params import load_plant_params

    assert plots.default_relief_bar() == load_plant_params().p_relief
    paths = plots.plot_run(_cols(), tmp_path)
    assert (tmp_path / "pressures.png") in paths


def test_missing_optional_columns_are_tolerated(plots, tmp_path: Path) -> None:
    cols = _cols()
    del cols["omega_input"], cols["e_w"], cols["p1"], cols["p2"]
    paths = plots.plot_run(cols, tmp_path)
    # e_w is derived from omega - omega_d; no pressures -> no pressure figure
    assert sorted(p.name for p in paths) == ["tracking_error.png", "velocity.png"]


def test_all_nan_column_counts_as_missing(plots, tmp_path: Path) -> None:
    cols = {"t": np.arange(10.0), "p1": np.full(10, np.nan), "p2": np.full(10, np.nan)}
    assert plots.plot_run(cols, tmp_path) == []
    assert not (tmp_path / "pressures.png").exists()


def test_no_time_column_writes_nothing(plots, tmp_path: Path) -> None:
    cols = _cols()
    del cols["t"]
    assert plots.plot_run(cols, tmp_path) == []


@pytest.mark.parametrize("names", [("ARC", "DRC", "PI"), ("ARC",)])
def test_error_overlay(plots, tmp_path: Path, names: tuple[str, ...]) -> None:
    runs = {n: _cols() for n in names}
    out = plots.plot_error_overlay(runs, tmp_path / "sub" / "overlay.png", title="flat")
    assert out == tmp_path / "sub" / "overlay.png"
    assert _is_png(out)


def test_long_lines_are_drawn_as_their_envelope_and_keep_every_peak(plots, tmp_path: Path) -> None:
    from hil.runs.plots import PLOT_BINS, envelope

    n = 720_001  # an hour at 200 Hz
    t = np.arange(n) * 0.005
    y = np.sin(t)
    y[123_457] = 7.0  # one sample spike
    y[400_000:400_010] = np.nan
    y[600_000:600_000 + 3 * (n // PLOT_BINS)] = np.nan  # a gap covering whole bins
    tb, lo, hi = envelope(t, y)
    assert tb.size == lo.size == hi.size == PLOT_BINS
    assert np.nanmax(hi) == 7.0 and np.nanmin(lo) == pytest.approx(-1.0, abs=1e-6)
    assert np.all(np.diff(tb) > 0) and tb[0] == 0.0
    assert np.all((lo <= hi) | np.isnan(lo))
    assert np.isnan(hi).any() and np.isnan(lo).any()  # the long gap stays a gap
    assert not np.isnan(hi[np.searchsorted(tb, t[400_005]) - 1])  # the short one is bridged
    paths = plots.plot_run({"t": t, "omega": y, "omega_d": np.cos(t), "e_w": y - np.cos(t),
                      "p1": 100 + y, "p2": 50 + y}, tmp_path)
    assert [p.name for p in paths] == ["velocity.png", "pressures.png", "tracking_error.png"]
