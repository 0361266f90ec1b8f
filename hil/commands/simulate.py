"""``hil simulate`` and ``hil compare``: batch closed-loop runs that reproduce the paper."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from controller.nominal import NominalModel
from controller.params import (
    DEFAULT_SET,
    PAPER_SET,
    ControllerParams,
    load_controller_params,
    set_file,
)
from hil.commands import lab
from hil.commands.args import (
    MODEL_HELP,
    PLANT_DT,
    add_batch_loop_args,
    add_model_arg,
    delay_seconds,
    load_checked_scenario,
    load_model,
    model_text,
    params_text,
    sensors_label,
)
from hil.commands.signals import StopSignals
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import print_table, progress_bar, summary_table
from hil.runs.plot_process import PlotProcess
from hil.runs.results import default_run_dir, error_bounds, metrics_document, write_run
from hil.runs.verdict import load_bounds, verdict_line
from hil.sim.batch import load_loop, run_batch
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import sensor_preset

CONTROLLERS = ("arc", "drc", "pi")
#: ``hil compare`` without --controller and --params: (controller, parameter set) per row --
#: ARC-N (the default set), the paper's ARC, and the paper's DRC and PI baselines
COMPARE_DEFAULT_ROWS = (("arc", DEFAULT_SET), ("arc", PAPER_SET), ("drc", PAPER_SET),
                        ("pi", PAPER_SET))


SUMMARY = ("scenario", "controller", "rms_e_w", "max_abs_e_w", "max_p1", "max_p2",
           "relief_open_s", "spool_saturated_fraction", "realtime_factor", "verdict")
#: short column headers for an 80-column terminal (units: rad/s, bar, s, fraction, x)
HEADERS = ("scenario", "ctrl", "RMS e_w", "max|e_w|", "max p1", "max p2", "relief s", "sat",
           "RT x", "verdict")


def _add_common(p: argparse.ArgumentParser, params_help: str = f"default: {DEFAULT_SET}",
                params_default: str | None = DEFAULT_SET, repeat: bool = False) -> None:
    p.add_argument("--params", default=params_default, action="append" if repeat else "store",
                   help=f"controller parameter set name or TOML file ({params_help})")
    p.add_argument("--plant-dt", type=PLANT_DT, default=0.0005, metavar="S",
                   help="plant RK4 step [s] (default 0.0005)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a fresh folder under ./runs/)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="batch closed-loop simulation (no bus, no clock)")
    p.add_argument("--scenario", default="paper-flat", help="built-in name or scenario TOML file")
    p.add_argument("--controller", choices=CONTROLLERS, default="arc")
    add_batch_loop_args(p)
    _add_common(p)
    add_model_arg(p)
    p.set_defaults(func=cmd_simulate)

    c = sub.add_parser("compare", help="ARC-N vs the paper's ARC vs DRC vs PI on one or more "
                       "scenarios")
    c.add_argument("--scenario", action="append", default=None,
                   help="scenario (repeatable; default: paper-flat and paper-slope)")
    c.add_argument("--controller", action="append", choices=CONTROLLERS, default=None,
                   help="controller (repeatable; default: arc, drc, pi on each --params; with "
                   f"neither option: arc on {DEFAULT_SET} (ARC-N), then arc, drc and pi on "
                   f"{PAPER_SET})")
    add_batch_loop_args(c)
    _add_common(c, f"repeatable: every --controller on every set, each row labelled by its "
                f"set; default: {DEFAULT_SET}; with neither --controller nor --params the "
                "rows of --controller's default", params_default=None, repeat=True)
    c.add_argument("--model", type=Path, action="append", default=None, metavar="FILE",
                   help=MODEL_HELP + "; repeatable: every row on every model, each row "
                   "labelled by its model's file name too (default: Table 2 alone)")
    c.set_defaults(func=cmd_compare)


def _row(doc: dict) -> list[object]:
    return [(doc.get(k) or {}).get("result", "") if k == "verdict" else doc.get(k, "")
            for k in SUMMARY]


def cmd_simulate(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    with PlotProcess() as plotter:  # imports matplotlib on the other core while the run goes
        return _simulate(args, plotter)


def _simulate(args: argparse.Namespace, plotter: PlotProcess) -> int:
    scenario = load_checked_scenario(args.scenario)
    sensors = sensors_label(args.sensors, scenario)
    if args.sensors != "scenario":
        scenario = dataclasses.replace(scenario, sensors=sensor_preset(args.sensors))
    params = load_controller_params(args.params)
    model = load_model(args.model)
    delay_s = delay_seconds(args.delay_ms, args.plant_dt)
    out = check_output_dir(args.out or default_run_dir(
        f"simulate-{scenario.name}-{args.controller}"))
    with StopSignals() as stop:
        with progress_bar(f"{args.controller} on {scenario.name}") as update:
            run = run_batch(scenario, args.controller, params, plant_dt=args.plant_dt,
                            on_progress=update, delay_s=delay_s, seed=args.seed,
                            stop=stop.event, timeseries=out / "timeseries.csv", model=model)
        complete = bool(run.metrics.get("complete", True))
        bounds = load_bounds(scenario.name)
        paths = write_run(run, out, extra={"delay_s": delay_s, "seed": args.seed,
                                           "sensors": args.sensors,
                                           "sensors_used": sensors},
                          complete=complete, plotter=plotter, bounds=bounds)
    print_table(summary_table("hil simulate", HEADERS, [_row(metrics_document(run))]))
    print(f"{law_label(args.controller, params)} (parameter set "
          f"{params_text(args.params, params.name)}), {model_text(model)}, sensors "
          f"{sensors}, loop delay {args.delay_ms:g} ms, seed {args.seed}")
    print(verdict_line(run.metrics["verdict"], bounds))  # type: ignore[arg-type]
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


@dataclass(frozen=True)
class CompareRow:
    """One row of ``hil compare`` per scenario: a control law on a parameter set."""

    kind: str  #: arc, drc, pi
    params: ControllerParams
    law: str  #: what runs, in words (:func:`law_label`: ARC-N, ARC, DRC, PI)
    set_name: str  #: the set's name in this comparison (:func:`set_name`, unique)
    folder: str  #: its run folder under the scenario's: ``[<model>/]<set>/<law>``
    model: NominalModel | None = None  #: the controller's nominal model (None: Table 2)
    #: the model's name in this comparison when there are several (``""``: one model)
    model_name: str = ""

    @property
    def label(self) -> str:
        """The row's name in the table and the plot: the law and its set, ``ARC-N (arc-n)``,
        ``ARC (arc-paper)``, and the model's name when several are compared (``ARC-N
        (arc-n, machine)``): two rows never share a label."""
        more = f", {self.model_name}" if self.model_name else ""
        return f"{self.law} ({self.set_name}{more})"


def compare_rows(controllers: list[str] | None, sets: list[str] | None,
                 models: list[Path] | None = None) -> list[CompareRow]:
    """The rows of a comparison: every controller (default arc, drc, pi) on every set
    (default :data:`DEFAULT_SET`), set-major; with neither, :data:`COMPARE_DEFAULT_ROWS`;
    all of them on each of ``models`` (machine files, model-major; default Table 2)."""
    if controllers is None and sets is None:
        wanted = list(COMPARE_DEFAULT_ROWS)
    else:
        wanted = [(k, name) for name in dict.fromkeys(sets or [DEFAULT_SET])
                  for k in dict.fromkeys(controllers or CONTROLLERS)]
    loaded = {name: load_controller_params(name) for _, name in wanted}
    # a name and folder per set, numbered when two sets would share one
    names: dict[str, str] = {}
    for arg, p in loaded.items():
        base, n = set_name(arg, p), 1
        while (name := base if n == 1 else f"{base}-{n}") in names.values():
            n += 1
        names[arg] = name
    nominal = [load_model(m) for m in dict.fromkeys(models or [])] or [None]
    model_names = _model_names(nominal) if len(nominal) > 1 else [""]
    return [CompareRow(k, loaded[arg], law_label(k, loaded[arg]), names[arg],
                       (f"{mname}/" if mname else "")
                       + f"{names[arg]}/{law_label(k, loaded[arg]).lower()}",
                       model, mname)
            for model, mname in zip(nominal, model_names, strict=True) for k, arg in wanted]


def _model_names(models: list[NominalModel | None]) -> list[str]:
    """A name per model of a comparison: its file's stem (``table2`` for the default),
    numbered when two would share one."""
    out: list[str] = []
    for m in models:
        base, n = (m.path.stem if m is not None else "table2"), 1
        while (name := base if n == 1 else f"{base}-{n}") in out:
            n += 1
        out.append(name)
    return out


def set_name(arg: str, params: ControllerParams) -> str:
    """What a row calls the set of ``--params arg``: the shipped set's name; for a file its
    ``name``, or its file name's stem when it kept the name of the set it is based on (a
    ``base = "arc-n"`` file without a name of its own is not arc-n)."""
    if set_file(arg) is not None:
        return params.name
    return Path(arg).stem if set_file(params.name) is not None else params.name


#: what the speed columns of the comparison measure (the table's note)
SPEED_NOTE = (
    "RT x: simulated time over the wall time of the row's run (the compiled loop, recording "
    "every row, writing timeseries.csv); loop RT x: over the closed loop alone. Neither counts "
    "a one-time cost: before the rows of each scenario the compiled loop of every kind was "
    "loaded (or compiled) and the scenario's first row was run once untimed (the plant's "
    "per-scenario grids), {warm_s:.2f} s in all.")


def comparison_markdown(docs: list[dict], conditions: str = "", warm_s: float = 0.0) -> str:
    """The compare rows as one Markdown table: ``conditions`` (sensors, delay, seed) above
    it, the speed and verdict notes below; the ratio column is against each scenario's first
    ARC row (ARC-N by default)."""
    arc: dict[str, float] = {}
    ref_label = "ARC"
    for d in docs:
        if d["controller"] == "arc" and d["scenario"] not in arc:
            arc[d["scenario"]] = d["rms_e_w"]
            ref_label = d.get("label", "ARC")
    lines = [conditions, ""] if conditions else []
    lines += ["| scenario | controller (parameter set) | RMS e_w [rad/s] | max abs e_w [rad/s] |"
              " max p1 [bar] | max p2 [bar] | relief open [s] | spool saturated |"
              f" RMS vs {ref_label} | verdict | RT x | loop RT x |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        ratio = d["rms_e_w"] / arc[d["scenario"]] if d["scenario"] in arc else float("nan")
        lines.append(
            f"| {d['scenario']} | {d.get('label', d['controller'])}"
            f" | {d['rms_e_w']:.3e} | {d['max_abs_e_w']:.3e}"
            f" | {d['max_p1']:.1f} | {d['max_p2']:.1f} | {d['relief_open_s']:.3f}"
            f" | {d['spool_saturated_fraction']:.1%} | {ratio:.1f}x | {_verdict_cell(d)}"
            f" | {_speed(d.get('realtime_factor'))} | {_speed(d.get('loop_realtime_factor'))} |"
        )
    lines += ["", SPEED_NOTE.format(warm_s=warm_s),
              "verdict: against the bounds of hil/configs/bounds.toml (docs/outputs.md, "
              "\"The verdict\"); a fail names the checks that failed (their values and bounds in "
              "comparison.json and each run's metrics.json)."]
    return "\n".join(lines) + "\n"


def _verdict_cell(d: dict) -> str:
    v = d.get("verdict") or {}
    if not v:
        return ""
    failed = v.get("failed_checks") or []
    return str(v["result"]) + (f" ({', '.join(failed)})" if failed else "")


def _speed(x: object) -> str:
    return f"{x:.0f}" if isinstance(x, (int, float)) else ""


def warm_up(scenario: Scenario, rows: list[CompareRow], plant_dt: float, delay_s: float,
            seed: int) -> float:
    """Pay the one-time costs before the timed rows of ``scenario``: load (or compile) the
    compiled loop of every kind of row, then run the first row once untimed (the plant's
    per-scenario caches); returns the seconds it took."""
    t0 = time.perf_counter()
    for row in rows:
        load_loop(scenario, row.kind, row.params, plant_dt, row.model)
    run_batch(scenario, rows[0].kind, rows[0].params, plant_dt=plant_dt, delay_s=delay_s,
              seed=seed, model=rows[0].model)
    return time.perf_counter() - t0


def cmd_compare(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)
    from hil.runs.plots import plot_error_overlay, plot_error_panels

    scenarios = [load_checked_scenario(s) for s in (args.scenario or ["paper-flat", "paper-slope"])]
    delay_s = delay_seconds(args.delay_ms, args.plant_dt)
    rows = compare_rows(args.controller, args.params, args.model)
    models = list(dict.fromkeys(model_text(r.model) for r in rows))
    used = {sc.name: sensors_label(args.sensors, sc) for sc in scenarios}
    if args.sensors != "scenario":
        scenarios = [dataclasses.replace(sc, sensors=sensor_preset(args.sensors))
                     for sc in scenarios]
    conditions = (f"Sensors {', '.join(sorted(set(used.values())))}; loop delay "
                  f"{args.delay_ms:g} ms; seed {args.seed}; plant step {args.plant_dt * 1e3:g} ms; "
                  f"controller {'; '.join(models)}.")
    out: Path = check_output_dir(args.out or default_run_dir("compare"))
    docs: list[dict] = []
    total = len(scenarios) * len(rows)
    warm_s = 0.0
    panels: dict[str, tuple[dict, dict[str, float]]] = {}  # the one figure of the table
    with StopSignals() as stop, progress_bar(f"compare: {total} runs") as update:
        n = 0
        for sc in scenarios:
            if stop.stopped:
                break
            warm_s += warm_up(sc, rows, args.plant_dt, delay_s, args.seed)
            bounds = load_bounds(sc.name)
            runs = {}
            for row in rows:
                if stop.stopped:
                    break
                folder = out / sc.name / row.folder
                run = run_batch(sc, row.kind, row.params, plant_dt=args.plant_dt,
                                on_progress=lambda f, n=n: update((n + f) / total),
                                delay_s=delay_s, seed=args.seed,
                                stop=stop.event, timeseries=folder / "timeseries.csv",
                                model=row.model)
                n += 1
                extra = {"delay_s": delay_s, "seed": args.seed, "sensors": args.sensors,
                         "sensors_used": used[sc.name]}
                write_run(run, folder, extra=extra,
                          complete=bool(run.metrics.get("complete", True)), bounds=bounds)
                runs[row.label] = run.columns
                docs.append({"label": row.label, "law": row.law, "set": row.set_name,
                             "folder": row.folder, **metrics_document(run, extra)})
            if runs:
                plot_error_overlay(runs, out / f"tracking_error_{sc.name}.png",
                                   title=f"Velocity tracking error, {sc.name} (sensors "
                                   f"{used[sc.name]}, delay {args.delay_ms:g} ms)",
                                   e_w_bounds=error_bounds(bounds))
                panels[sc.name] = (runs, error_bounds(bounds))
    if panels:
        plot_error_panels(panels, out / "tracking_error.png",
                          title=f"Velocity tracking error: {conditions.rstrip('.')}")
    atomic_text(out / "comparison.json", json.dumps(docs, indent=2) + "\n")
    atomic_text(out / "comparison.md", comparison_markdown(docs, conditions, warm_s))
    print_table(summary_table("hil compare", HEADERS,
                              [_row({**d, "controller": d["label"]}) for d in docs]))
    print(conditions)
    print(SPEED_NOTE.format(warm_s=warm_s))
    print(out / "comparison.md")
    print(out)
    return stop.exit_code
