"""The sensor-noise table (docs/tuning.md): the paper's ARC, ARC-N (set arc-n) and DRC at each
sensor noise level and seed, flat and slope (batch simulation; figures are deterministic).

Rows: the issue's noise levels (``realistic`` with the sigmas overridden, no delay), the
1e-3 / 1 bar / 1 mrad level with 2 ms of loop delay, and the ``machine`` preset (with the
300 Hz pump ripple) with 2 ms. Columns per controller: RMS true e_w [rad/s], spool saturated
[fraction], relief open [s], spool sign changes. Prints a Markdown table (docs/tuning.md §5)
and writes it with the raw rows as JSON when ``--out`` is given. Reported, never asserted
(tests/hil/sim/test_machine_sensors.py asserts the goal figures).

    .venv/bin/python benchmarks/bench_sensors.py --seeds 0,1,2 --out runs/bench-sensors
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from controller.params import load_controller_params
from hil.sim.batch import run_batch
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import SensorConfig

#: (label, sensors, delay [s])
LEVELS: list[tuple[str, SensorConfig, float]] = [
    ("0 / 0 (ideal)", SensorConfig.preset("ideal"), 0.0),
    ("2e-4 / 0.2 (realistic)", SensorConfig.preset("realistic"), 0.0),
    ("5e-4 / 0.5", SensorConfig.preset("realistic", sigma_omega=5e-4, sigma_p=0.5), 0.0),
    ("1e-3 / 1.0", SensorConfig.preset("realistic", sigma_omega=1e-3, sigma_p=1.0), 0.0),
    ("1e-3 / 1.0, σ_q 1 mrad, 2 ms", SensorConfig.preset(
        "realistic", sigma_omega=1e-3, sigma_p=1.0, sigma_q=1e-3), 0.002),
    ("0 / 0 (ideal), 2 ms", SensorConfig.preset("ideal"), 0.002),
    ("`machine` (+ 2 bar ripple), 2 ms", SensorConfig.preset("machine"), 0.002),
]
CONTROLLERS = (("ARC today", "arc", "swing-hil"), ("ARC-N", "arc", "swing-hil-machine"),
               ("DRC", "drc", "swing-hil"))


def measure(seeds: list[int]) -> list[dict[str, object]]:
    rows = []
    params = {p: load_controller_params(p) for _, _, p in CONTROLLERS}
    for label, sensors, delay in LEVELS:
        for seed in (seeds if sensors.noisy else seeds[:1]):
            for scenario in ("paper-flat", "paper-slope"):
                sc = dataclasses.replace(load_scenario(scenario), sensors=sensors)
                row: dict[str, object] = {"level": label, "seed": seed, "scenario": scenario,
                                          "delay_s": delay}
                for name, kind, p in CONTROLLERS:
                    m = run_batch(sc, kind, params[p], seed=seed, delay_s=delay).metrics
                    row[name] = {k: m[k] for k in ("rms_e_w", "spool_saturated_fraction",
                                                    "relief_open_s", "spool_sign_changes")}
                rows.append(row)
                print(".", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return rows


def _cell(m: dict[str, object]) -> str:
    return (f"{m['rms_e_w']:.2e} · {m['spool_saturated_fraction']:.0%} · "
            f"{m['relief_open_s']:.2f} s · {m['spool_sign_changes']}")


def markdown(rows: list[dict[str, object]]) -> str:
    head = ("| σ_ω [rad/s] / σ_p [bar] | seed | ground | ARC today | ARC-N (swing-hil-machine) "
            "| DRC | DRC / ARC-N |\n|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        new = r["ARC-N"]["rms_e_w"]  # type: ignore[index]
        drc = r["DRC"]["rms_e_w"]  # type: ignore[index]
        lines.append(f"| {r['level']} | {r['seed']} | {str(r['scenario'])[6:]} | "
                     f"{_cell(r['ARC today'])} | {_cell(r['ARC-N'])} | {_cell(r['DRC'])} | "  # type: ignore[arg-type]
                     f"{drc / new:.1f}× |")  # type: ignore[operator]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = measure([int(s) for s in a.seeds.split(",")])
    md = markdown(rows)
    print("cells: RMS e_w · spool saturated · relief open · valve sign changes")
    print(md)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "sensors.md").write_text(md)
        (a.out / "sensors.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
