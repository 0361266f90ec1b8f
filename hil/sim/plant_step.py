"""Open-loop valve step on the plant alone: numbers, a PNG and a JSON (``hil plant step``).

At t = 0 the solenoid currents for a constant spool opening are applied (and refreshed every
control period, so the valve watchdog stays satisfied); the plant integrates the scenario's
link motion, slope and payload; the operator command of the scenario is not used.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from hil.common.outputs import atomic_text
from plant_emulator.plant import Plant
from plant_emulator.scenario import Scenario
from plant_emulator.valve import currents_for_opening, spool_command

#: how often the valve command is refreshed [s] (the controller's period)
COMMAND_PERIOD_S = 0.005


class PlantStepError(ValueError):
    """Bad arguments for the plant step run."""

    user_error = True


@dataclass(frozen=True)
class PlantStepResult:
    """Time series (one row per RK4 step) and summary numbers of a valve step."""

    t: np.ndarray  #: [s]
    omega: np.ndarray  #: [rad/s]
    p1: np.ndarray  #: [bar]
    p2: np.ndarray  #: [bar]
    x_v: np.ndarray  #: spool opening [-1, 1]
    x_cmd: np.ndarray  #: spool command [-1, 1]
    numbers: dict[str, float | str]


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches ``level`` (linear interpolation), NaN if never."""
    idx = np.nonzero(y >= level)[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))


def spool_step_numbers(t: np.ndarray, x: np.ndarray, target: float) -> dict[str, float]:
    """10-90 % rise time [ms], overshoot [%] and peak time [ms] of a spool step to ``target``."""
    if target == 0.0:
        return {"spool_rise_time_ms": math.nan, "spool_overshoot_pct": math.nan,
                "spool_peak_time_ms": math.nan}
    y = x / target
    rise = _crossing(t, y, 0.9) - _crossing(t, y, 0.1)
    i = int(np.argmax(y))
    return {"spool_rise_time_ms": 1e3 * rise,
            "spool_overshoot_pct": 100.0 * max(float(y[i]) - 1.0, 0.0),
            "spool_peak_time_ms": 1e3 * float(t[i])}


def run_plant_step(
    scenario: Scenario, opening: float, duration_s: float, dt: float = 0.0005
) -> PlantStepResult:
    """Apply the valve opening ``opening`` in [-1, 1] at t = 0 for ``duration_s`` [s]."""
    if not (math.isfinite(opening) and -1.0 <= opening <= 1.0):
        raise PlantStepError(f"--opening: must be in [-1, 1], got {opening!r}")
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 600.0):
        raise PlantStepError(f"--duration: must be in (0, 600] s, got {duration_s!r}")
    if not (math.isfinite(dt) and 1e-5 <= dt <= 2e-3):
        raise PlantStepError(f"--dt: must be in [1e-5, 2e-3] s, got {dt!r}")
    plant = Plant.from_scenario(scenario, dt=dt)
    i_a, i_b = currents_for_opening(opening, plant.params)
    n = round(duration_s / dt)
    per_cmd = max(1, round(COMMAND_PERIOD_S / dt))
    x_cmd_value = spool_command(i_a, i_b, plant.params)  # constant: refreshed, never expires
    rows = np.empty((n + 1, 5))
    wall0 = time.perf_counter()
    for k in range(n + 1):
        if k % per_cmd == 0:
            plant.set_valve_currents(i_a, i_b)
        s = plant.state
        rows[k] = (plant.t, s.omega, s.p1, s.p2, s.x_v)
        if k < n:
            plant.step()
    wall = time.perf_counter() - wall0
    t, omega, p1, p2, x_v = (rows[:, j] for j in range(5))
    x_cmd = np.full_like(t, x_cmd_value)
    tail = t >= t[-1] - max(0.1 * duration_s, dt)
    numbers: dict[str, float | str] = {
        "scenario": scenario.name,
        "opening": opening,
        "i_a_mA": i_a,
        "i_b_mA": i_b,
        "duration_s": float(t[-1]),
        "dt_s": dt,
        "steady_omega_rad_s": float(np.mean(omega[tail])),
        "final_omega_rad_s": float(omega[-1]),
        "max_abs_omega_rad_s": float(np.max(np.abs(omega))),
        "peak_p1_bar": float(np.max(p1)),
        "peak_p2_bar": float(np.max(p2)),
        "min_p1_bar": float(np.min(p1)),
        "min_p2_bar": float(np.min(p2)),
        "final_P_L_bar": float(p1[-1] - p2[-1]),
        "relief_open_s": plant.relief_open_time_s,
        **spool_step_numbers(t, x_v, float(x_cmd[0])),
        "plant_speed_x_realtime": float(t[-1]) / wall if wall > 0 else math.inf,
    }
    return PlantStepResult(t, omega, p1, p2, x_v, x_cmd, numbers)


def default_out_dir(root: Path | str = "runs") -> Path:
    """A fresh ``runs/plant-step-<timestamp>/`` folder name (not created)."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"plant-step-{stamp}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def plot_step(result: PlantStepResult, path: Path) -> None:
    """Write omega, p1/p2 and spool vs t as a PNG (matplotlib, no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 10), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2, ax3, ax4 = fig.subplots(4, 1)
    ax2.sharex(ax1)
    ax3.sharex(ax1)
    nb = result.numbers
    fig.suptitle(f"Open-loop valve step, opening {nb['opening']:g} ({nb['scenario']})")
    ax1.plot(result.t, result.omega, label="omega")
    ax1.set_ylabel("swing velocity [rad/s]")
    ax2.plot(result.t, result.p1, label="p1 (port A)")
    ax2.plot(result.t, result.p2, label="p2 (port B)")
    ax2.set_ylabel("pressure [bar]")
    ax2.legend(loc="best")
    ax3.plot(result.t, result.x_v, label="spool x_v")
    ax3.plot(result.t, result.x_cmd, "--", label="command x_cmd")
    ax3.set_ylabel("spool opening [-]")
    ax3.set_xlabel("t [s]")
    ax3.legend(loc="best")
    zoom = result.t <= 0.06
    ax4.plot(1e3 * result.t[zoom], result.x_v[zoom], label="spool x_v")
    ax4.plot(1e3 * result.t[zoom], result.x_cmd[zoom], "--", label="command x_cmd")
    ax4.set_title(f"spool step (rise {nb['spool_rise_time_ms']:.2f} ms, overshoot "
                  f"{nb['spool_overshoot_pct']:.2f} %)", fontsize=10)
    ax4.set_ylabel("spool opening [-]")
    ax4.set_xlabel("t [ms]")
    for ax in (ax1, ax2, ax3, ax4):
        ax.grid(True, alpha=0.3)
    from hil.runs.plots import save_png

    save_png(fig, path, dpi=100)


def write_step(result: PlantStepResult, out_dir: Path) -> tuple[Path, Path]:
    """Write ``plant_step.png`` and ``plant_step.json`` into ``out_dir``; return both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, js = out_dir / "plant_step.png", out_dir / "plant_step.json"
    plot_step(result, png)
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in result.numbers.items()}
    atomic_text(js, json.dumps(clean, indent=2) + "\n")
    return png, js


def summary_lines(numbers: dict[str, float | str]) -> list[str]:
    """A short table of the step's numbers."""
    rows = [
        ("steady omega (last 10 %)", "steady_omega_rad_s", "rad/s", "{:.4f}"),
        ("peak p1", "peak_p1_bar", "bar", "{:.1f}"),
        ("peak p2", "peak_p2_bar", "bar", "{:.1f}"),
        ("min p1 / p2", None, "bar", ""),
        ("relief open", "relief_open_s", "s", "{:.3f}"),
        ("spool rise time 10-90 %", "spool_rise_time_ms", "ms", "{:.2f}"),
        ("spool overshoot", "spool_overshoot_pct", "%", "{:.2f}"),
        ("plant speed", "plant_speed_x_realtime", "x real time", "{:.0f}"),
    ]
    out = [f"plant step: scenario {numbers['scenario']}, opening {numbers['opening']:g} "
           f"(i_a {numbers['i_a_mA']:g} mA, i_b {numbers['i_b_mA']:g} mA), "
           f"{numbers['duration_s']:g} s"]
    for label, key, unit, fmt in rows:
        if key is None:
            val = f"{numbers['min_p1_bar']:.1f} / {numbers['min_p2_bar']:.1f}"
        else:
            v = numbers[key]
            val = fmt.format(v) if isinstance(v, float) and math.isfinite(v) else "n/a"
        out.append(f"  {label:<26} {val:>12} {unit}")
    return out
