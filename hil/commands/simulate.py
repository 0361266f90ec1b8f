"""``hil simulate`` and ``hil compare``: batch closed-loop runs that reproduce the paper."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from controller.params import DEFAULT_SET, PAPER_SET, ControllerParams, load_controller_params
from hil.commands import lab
from hil.commands.args import PLANT_DT, SEED, load_checked_scenario, number
from hil.commands.signals import StopSignals
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import print_table, progress_bar, summary_table
from hil.runs.plot_process import PlotProcess
from hil.runs.results import default_run_dir, metrics_document, write_run
from hil.sim.batch import run_batch
from plant_emulator.sensors import PRESETS as SENSOR_PRESETS
from plant_emulator.sensors import sensor_preset

CONTROLLERS = ("arc", "drc", "pi")
#: ``hil compare`` without --controller and --params: (controller, parameter set) per row --
#: ARC-N (the default set), the paper's ARC, and the paper's DRC and PI baselines
COMPARE_DEFAULT_ROWS = (("arc", DEFAULT_SET), ("arc", PAPER_SET), ("drc", PAPER_SET),
                        ("pi", PAPER_SET))


class SimulateArgError(ValueError):
    user_error = True
SUMMARY = ("scenario", "controller", "rms_e_w", "max_abs_e_w", "max_p1", "max_p2",
           "relief_open_s", "spool_saturated_fraction", "realtime_factor")
#: short column headers for an 80-column terminal (units: rad/s, bar, s, fraction, x)
HEADERS = ("scenario", "ctrl", "RMS e_w", "max|e_w|", "max p1", "max p2", "relief s", "sat",
           "RT x")


def _add_common(p: argparse.ArgumentParser, params_help: str = f"default: {DEFAULT_SET}",
                params_default: str | None = DEFAULT_SET) -> None:
    p.add_argument("--params", default=params_default,
                   help=f"controller parameter set name or TOML file ({params_help})")
    p.add_argument("--plant-dt", type=PLANT_DT, default=0.0005, metavar="S",
                   help="plant RK4 step [s] (default 0.0005)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a fresh folder under ./runs/)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="batch closed-loop simulation (no bus, no clock)")
    p.add_argument("--scenario", default="paper-flat", help="built-in name or scenario TOML file")
    p.add_argument("--controller", choices=CONTROLLERS, default="arc")
    p.add_argument("--sensors", default="scenario", choices=("scenario", *SENSOR_PRESETS),
                   help="sensor model: the scenario's [sensors] (default) or a preset in its "
                   "place (machine: machine-grade noise and pump ripple)")
    p.add_argument("--seed", type=SEED, default=0,
                   help="sensor noise seed (integer >= 0; default 0)")
    p.add_argument("--delay-ms", type=number(0.0, 1000.0), default=0.0, metavar="MS",
                   help="hold each valve command back MS ms after its sample (0..1000, a "
                   "multiple of --plant-dt; more than one period means several commands in "
                   "flight): the loop delay of a real bus, for delay-margin studies (default 0)")
    _add_common(p)
    p.set_defaults(func=cmd_simulate)

    c = sub.add_parser("compare", help="ARC-N vs the paper's ARC vs DRC vs PI on one or more "
                       "scenarios")
    c.add_argument("--scenario", action="append", default=None,
                   help="scenario (repeatable; default: paper-flat and paper-slope)")
    c.add_argument("--controller", action="append", choices=CONTROLLERS, default=None,
                   help="controller (repeatable; default: arc, drc, pi on --params; with "
                   f"neither option: arc on {DEFAULT_SET} (ARC-N), then arc, drc and pi on "
                   f"{PAPER_SET})")
    _add_common(c, f"default: {DEFAULT_SET}; with neither --controller nor --params the "
                "rows of --controller's default", params_default=None)
    c.set_defaults(func=cmd_compare)


def _row(doc: dict) -> list[object]:
    return [doc.get(k, "") for k in SUMMARY]


def cmd_simulate(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    with PlotProcess() as plotter:  # imports matplotlib on the other core while the run goes
        return _simulate(args, plotter)


def _simulate(args: argparse.Namespace, plotter: PlotProcess) -> int:
    scenario = load_checked_scenario(args.scenario)
    if args.sensors != "scenario":
        scenario = dataclasses.replace(scenario, sensors=sensor_preset(args.sensors))
    params = load_controller_params(args.params)
    delay_s = args.delay_ms * 1e-3
    steps = delay_s / args.plant_dt
    if abs(steps - round(steps)) > 1e-9:
        raise SimulateArgError(
            f"--delay-ms {args.delay_ms}: must be a multiple of --plant-dt "
            f"({args.plant_dt * 1e3:g} ms)")
    out = check_output_dir(args.out or default_run_dir(
        f"simulate-{scenario.name}-{args.controller}"))
    with StopSignals() as stop:
        with progress_bar(f"{args.controller} on {scenario.name}") as update:
            run = run_batch(scenario, args.controller, params, plant_dt=args.plant_dt,
                            on_progress=update, delay_s=delay_s, seed=args.seed,
                            stop=stop.event, timeseries=out / "timeseries.csv")
        complete = bool(run.metrics.get("complete", True))
        paths = write_run(run, out, extra={"delay_s": delay_s, "seed": args.seed,
                                           "sensors": args.sensors},
                          complete=complete, plotter=plotter)
    print_table(summary_table("hil simulate", HEADERS, [_row(metrics_document(run))]))
    for p in paths:
        print(p)
    if stop.signum is not None:
        print(f"stopped by a signal at t = {run.metrics['sim_seconds']:.3f} s; wrote what ran "
              f"(complete: false) to {out}", file=sys.stderr)
    return stop.exit_code


def law_label(kind: str, params: ControllerParams) -> str:
    """What a compare row runs, in words: ``ARC-N`` / ``DRC-N`` when the set conditions the
    measurements (controller.factory then builds ARC-N), else ``ARC``, ``DRC``, ``PI``."""
    name = kind.upper()
    return f"{name}-N" if kind in ("arc", "drc") and params.conditioned else name


def comparison_markdown(docs: list[dict]) -> str:
    """The compare rows as a Markdown table; the ratio column is against each scenario's
    first ARC row (ARC-N by default)."""
    arc: dict[str, float] = {}
    ref_label = "ARC"
    for d in docs:
        if d["controller"] == "arc" and d["scenario"] not in arc:
            arc[d["scenario"]] = d["rms_e_w"]
            ref_label = d.get("label", "ARC")
    lines = ["| scenario | controller | parameter set | RMS e_w [rad/s] | max abs e_w [rad/s] |"
             f" max p1 [bar] | max p2 [bar] | relief open [s] | spool saturated |"
             f" RMS vs {ref_label} |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        ratio = d["rms_e_w"] / arc[d["scenario"]] if d["scenario"] in arc else float("nan")
        lines.append(
            f"| {d['scenario']} | {d.get('label', d['controller'])} | {d['params']}"
            f" | {d['rms_e_w']:.3e} | {d['max_abs_e_w']:.3e}"
            f" | {d['max_p1']:.1f} | {d['max_p2']:.1f} | {d['relief_open_s']:.3f}"
            f" | {d['spool_saturated_fraction']:.1%} | {ratio:.1f}x |"
        )
    return "\n".join(lines) + "\n"


def cmd_compare(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    from hil.runs.plots import plot_error_overlay

    scenarios = [load_checked_scenario(s) for s in (args.scenario or ["paper-flat", "paper-slope"])]
    if args.controller is None and args.params is None:
        wanted = list(COMPARE_DEFAULT_ROWS)
    else:
        wanted = [(k, args.params or DEFAULT_SET) for k in args.controller or CONTROLLERS]
    loaded = {name: load_controller_params(name) for _, name in wanted}
    # (kind, params, label); a row's folder is its label in lower case (arc-n, arc, drc, pi)
    rows = [(k, loaded[name], law_label(k, loaded[name])) for k, name in wanted]
    out: Path = check_output_dir(args.out or default_run_dir("compare"))
    docs: list[dict] = []
    total = len(scenarios) * len(rows)
    with StopSignals() as stop, progress_bar(f"compare: {total} runs") as update:
        n = 0
        for sc in scenarios:
            runs = {}
            for kind, params, label in rows:
                if stop.stopped:
                    break
                folder = out / sc.name / label.lower()
                run = run_batch(sc, kind, params, plant_dt=args.plant_dt,
                                on_progress=lambda f, n=n: update((n + f) / total),
                                stop=stop.event, timeseries=folder / "timeseries.csv")
                n += 1
                write_run(run, folder, complete=bool(run.metrics.get("complete", True)))
                runs[f"{label} ({params.name})"] = run.columns
                docs.append({"label": label, **metrics_document(run)})
            if runs:
                sets = ", ".join(dict.fromkeys(p.name for _, p, _ in rows))
                plot_error_overlay(runs, out / f"tracking_error_{sc.name}.png",
                                   title=f"Velocity tracking error, {sc.name} ({sets})")
    atomic_text(out / "comparison.json", json.dumps(docs, indent=2) + "\n")
    atomic_text(out / "comparison.md", comparison_markdown(docs))
    print_table(summary_table("hil compare", HEADERS,
                              [_row({**d, "controller": d["label"]}) for d in docs]))
    print(out / "comparison.md")
    print(out)
    return stop.exit_code
