"""``hil sweep``: one controller parameter over a list of values on one or more scenarios.

Writes ``sweep.json`` (the rows of :func:`hil.sim.sweep.sweep` plus the request) and ``sweep.png``
(RMS e_w and spool-saturated fraction against the value, log x for positive numbers) into the
output folder and prints a summary table. Example (the w_p sweep of docs/tuning.md)::

    hil sweep --param w_p --values 1e-9,4e-9,1e-8,4e-8,1e-7,4e-5 --out runs/wp
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.factory import CONTROLLER_KINDS
from controller.params import DEFAULT_SET, load_controller_params
from hil.commands import lab
from hil.commands.args import PLANT_DT, SEED, load_checked_scenario
from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import print_table, summary_table
from hil.runs.results import default_run_dir
from hil.sim.sweep import ROW_KEYS, SweepError, parse_value, sweep, sweepable_params
from plant_emulator.scenario import builtin_scenarios

#: columns of the printed table (a subset of ROW_KEYS) and their short headers
TABLE_KEYS = ("value", "scenario", "rms_e_w", "max_p", "min_p", "relief_open_s",
              "spool_saturated_fraction", "spool_sign_changes")
TABLE_HEADERS = ("value", "scenario", "RMS e_w", "max p", "min p", "relief s", "sat.",
                 "sign ch.")


def table_cells(row: dict[str, object]) -> list[object]:
    """One printed row: RMS e_w in e-notation [rad/s], pressures [bar] to 0.1, rest 3 digits."""
    cells: list[object] = []
    for k in TABLE_KEYS:
        v = row[k]
        if k == "rms_e_w" and isinstance(v, float):
            cells.append(f"{v:.2e}")
        elif k in ("max_p", "min_p") and isinstance(v, float):
            cells.append(f"{v:.1f}")
        elif k == "value" and isinstance(v, float):
            cells.append(f"{v:g}")
        else:
            cells.append(v)
    return cells


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="sweep one controller parameter on the batch simulation",
        description="Run the batch simulation once per value x scenario with one controller "
                    "parameter changed; write sweep.json and sweep.png, print a table.",
    )
    p.add_argument("--param", required=True, metavar="NAME",
                   help="ControllerParams field to sweep, e.g. w_p, pi_Kp, pi_Ki, include_Cs4, "
                        "k_w (allowed: " + ", ".join(sweepable_params()) + ")")
    p.add_argument("--values", required=True, metavar="V1,V2,...",
                   help="comma-separated values (numbers, or true/false for switches)")
    p.add_argument("--scenario", action="append", default=None, metavar="NAME|FILE",
                   help="scenario (repeatable; built-in: " + ", ".join(builtin_scenarios())
                        + ", or a TOML file; default: paper-flat and paper-slope)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, default="arc",
                   help="controller (default arc)")
    p.add_argument("--params", default=DEFAULT_SET,
                   help=f"base parameter set name or TOML file (default: {DEFAULT_SET})")
    p.add_argument("--set", action="append", default=None, metavar="NAME=VALUE",
                   help="hold another parameter at VALUE during the sweep (repeatable)")
    p.add_argument("--plant-dt", type=PLANT_DT, default=0.0005, metavar="S",
                   help="plant RK4 step [s] (default 0.0005)")
    p.add_argument("--seed", type=SEED, default=0, help="sensor noise seed (default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a fresh folder under ./runs/)")
    p.set_defaults(func=cmd_sweep)


def parse_overrides(items: list[str] | None) -> dict[str, object]:
    """``["pi_Ki=500", ...]`` -> ``{"pi_Ki": 500.0}`` (checked by the parameter rules)."""
    out: dict[str, object] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise SweepError(f"--set {item!r}: expected NAME=VALUE, e.g. pi_Ki=500")
        out[name.strip()] = parse_value(name.strip(), text)
    return out


def parse_values(name: str, text: str) -> list[object]:
    parts = [s for s in text.split(",") if s.strip()]
    if not parts:
        raise SweepError(f"--values {text!r}: give at least one value for {name!r}")
    return [parse_value(name, s) for s in parts]


def plot_sweep(rows: list[dict[str, object]], path: Path, title: str) -> None:
    """RMS e_w (log y) and spool-saturated fraction against the swept value, one line per
    scenario; log x when every value is a positive number, else categorical x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.runs.plots import save_png  # matplotlib (the lab extra) only when plotting

    values = list(dict.fromkeys(r["value"] for r in rows))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                  for v in values)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8.0, 6.0))
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        sel = [r for r in rows if r["scenario"] == sc]
        x = [r["value"] if numeric else values.index(r["value"]) for r in sel]
        ax1.plot(x, [r["rms_e_w"] for r in sel], "o-", label=str(sc))
        ax2.plot(x, [r["spool_saturated_fraction"] for r in sel], "o-", label=str(sc))
    if numeric:
        ax1.set_xscale("log")
    else:
        ax2.set_xticks(range(len(values)), [str(v) for v in values])
    ax1.set_yscale("log")
    ax1.set_ylabel("RMS e_w [rad/s]")
    ax2.set_ylabel("spool saturated [fraction]")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel(str(rows[0]["param"]))
    ax1.set_title(title)
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    save_png(fig, path, dpi=120)
    plt.close(fig)


def cmd_sweep(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    values = parse_values(args.param, args.values)
    overrides = parse_overrides(args.set)
    scenarios = [load_checked_scenario(s) for s in (args.scenario or ["paper-flat", "paper-slope"])]
    params = load_controller_params(args.params)
    out: Path = check_output_dir(args.out or default_run_dir(f"sweep-{args.param}"))
    rows = sweep(params, args.param, values, scenarios, controller=args.controller,
                 overrides=overrides, plant_dt=args.plant_dt, seed=args.seed)
    doc = {
        "param": args.param, "values": values, "controller": args.controller,
        "params": params.name, "overrides": overrides,
        "scenarios": [s.name for s in scenarios], "plant_dt": args.plant_dt, "seed": args.seed,
        "row_keys": list(ROW_KEYS), "rows": rows,
    }
    atomic_text(out / "sweep.json", json.dumps(json_safe(doc), indent=2) + "\n")
    title = f"{args.controller} ({params.name}): sweep of {args.param}"
    plot_sweep(rows, out / "sweep.png", title)
    print_table(summary_table(f"hil sweep {args.param} ({args.controller}, {params.name})",
                              TABLE_HEADERS, [table_cells(r) for r in rows]))
    print(out / "sweep.json")
    print(out / "sweep.png")
    return 0
