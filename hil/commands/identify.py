"""``hil identify LOG --out machine.toml [--report DIR]``: estimate the machine file from a
controller's CAN log of an excitation run (docs/identification.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from hil.commands.args import number

#: the valve delay's search range, in control periods before and after the logged command
DELAY_SPAN_PERIODS = (1.0, 2.0)
#: each log's last seconds held out of the fit and predicted in the report [s]: the
#: identify-excitation scenario's last segment (the swing with the links moving)
HOLDOUT_TAIL_S = 6.0


class IdentifyArgsError(ValueError):
    """Command line arguments that do not fit together (one line)."""

    user_error = True


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify", help="estimate the machine file (inertia, friction, bulk modulus, "
        "leakage) from a controller CAN log of an excitation run",
        description="Reads LOG (any format hil log reads: hil controller --log of the "
        "identify-excitation scenario), decodes omega, p1, p2, q and the valve currents "
        "through the DBC, fits eqs. (1) and (3) with the valve model (docs/identification.md) "
        "and writes the machine file (controller/params/machine_table2.toml's format) with "
        "every estimate +- its standard error; what the log does not excite is kept at the "
        "nominal and said so. Prints a table of estimate +- uncertainty against the nominal "
        "and the fit quality per equation; --report DIR adds identify.json, the residual "
        "plots and the identified model's omega and P_L against the measured ones on each "
        "log's held-out tail (with matplotlib). Exit 2 when the log cannot be fitted (too short, "
        "saturated, another DBC), with one line saying why.")
    p.add_argument("log", type=Path, nargs="+", metavar="LOG",
                   help="controller CAN log (.blf .asc .log .trc .csv .mf4); several logs "
                   "(each with its payload, --payload-1000kg) are fitted together: the "
                   "identify-excitation run with a known load and identify-excitation-empty "
                   "with the bucket empty separate the empty machine's inertia from the "
                   "payload's")
    p.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="the identified machine file to write (TOML)")
    p.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="folder for identify.json, residuals.png and prediction.png")
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the shipped one)")
    p.add_argument("--machine", type=Path, default=None, metavar="FILE",
                   help="the nominal machine file the fit starts from (default: "
                   "controller/params/machine_table2.toml, paper Table 2)")
    p.add_argument("--payload-1000kg", type=number(0.0, 100.0), nargs="+", default=None,
                   metavar="M", help="the payload in the bucket during each LOG's run "
                   "[1000 kg], one per LOG in their order (default, one LOG only: "
                   "plant_emulator/params.toml's, 3 t, as the identify-excitation scenario)")
    p.add_argument("--holdout-s", type=number(0.0, 600.0), default=HOLDOUT_TAIL_S,
                   metavar="S", help="each log's last S seconds are not fitted: the report "
                   f"predicts omega and P_L there (default {HOLDOUT_TAIL_S:g}: the "
                   "excitation's last segment, the links moving; 0: none)")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.set_defaults(func=cmd_identify)


def _nominal(args: argparse.Namespace) -> Any:
    from controller.model import MACHINE_FILE
    from plant_emulator.identify import Nominal
    from plant_emulator.machine import load_machine_truth
    from plant_emulator.params import load_plant_params

    plant = load_plant_params()
    machine = load_machine_truth(args.machine or MACHINE_FILE)
    return plant, Nominal.from_plant(machine, plant)


def payloads(args: argparse.Namespace, default_1000kg: float) -> list[float]:
    """Each LOG's payload [1000 kg]: ``--payload-1000kg``, one per log (the default for one
    log only)."""
    given = args.payload_1000kg
    if given is None:
        if len(args.log) > 1:
            raise IdentifyArgsError(f"{len(args.log)} logs: give each log's payload with "
                                    f"--payload-1000kg M1 M2 ... (in the logs' order)")
        return [default_1000kg]
    if len(given) != len(args.log):
        raise IdentifyArgsError(f"--payload-1000kg has {len(given)} values for "
                                f"{len(args.log)} logs: give one per log, in their order")
    return list(given)


def report_dict(result: Any, nominal: Any, signals: Any, log: Any) -> dict[str, Any]:
    """identify.json: every estimate, the fit quality, and the inertia over the logs' poses
    (``signals``, ``log``: one log's or a list, each with its payload)."""
    import numpy as np

    from plant_emulator.identify import INERTIA_GROUPS, Signals, inertia_columns

    sigs = [signals] if isinstance(signals, Signals) else list(signals)
    logs = [log] if isinstance(log, (str, Path)) else list(log)
    cols = np.concatenate([inertia_columns(nominal.machine, s.q, nominal.m_L if s.m_L is None
                                           else s.m_L) for s in sigs])
    names = (*INERTIA_GROUPS, "k_Icb")
    fitted = cols @ np.array([result.value(n) for n in names])
    nominal_I = cols.sum(axis=1)
    return {
        "log": str(logs[0]) if len(logs) == 1 else [str(x) for x in logs],
        "payload_1000kg": [nominal.m_L if s.m_L is None else s.m_L for s in sigs],
        "samples": int(sum(s.t.size for s in sigs)),
        "duration_s": float(sum(s.t[-1] - s.t[0] for s in sigs)),
        "estimates": {n: {"value": e.value, "std_error": e.std_error if math.isfinite(
            e.std_error) else None, "nominal": e.nominal, "identifiable": e.identifiable,
            "unit": e.unit} for n, e in result.estimates.items()},
        "quality": {k: {"equation": q.equation, "rms": q.rms, "r2": q.r2,
                        "rms_holdout": q.rms_holdout, "r2_holdout": q.r2_holdout,
                        "windows": q.windows, "rank": q.rank,
                        "singular_values": list(q.singular_values)}
                    for k, q in result.quality.items()},
        "inertia_1000kgm2": {"fitted_mean": float(fitted.mean()),
                             "nominal_mean": float(nominal_I.mean()),
                             "fitted_over_nominal_min": float(np.min(fitted / nominal_I)),
                             "fitted_over_nominal_max": float(np.max(fitted / nominal_I))},
    }


#: the note of a parameter the log does not excite on its own
NOT_ALONE = ("not identifiable alone: the nominal moved only along what the log excites "
             "(the combination over its poses)")


def format_table(rep: dict[str, Any]) -> str:
    """The printed table: estimate +- standard error against the nominal, then the fit."""
    lines = [f"{'parameter':<12} {'estimate':>12} {'+-':>10} {'nominal':>12}  unit / note"]
    for name, e in rep["estimates"].items():
        se = "" if e["std_error"] is None else f"{e['std_error']:.3g}"
        note = e["unit"] if e["identifiable"] else NOT_ALONE
        lines.append(f"{name:<12} {e['value']:>12.6g} {se:>10} {e['nominal']:>12.6g}  {note}")
    if "valve_delay_s" in rep:
        lines.append(f"valve command delay (logged -> valve): {1e3 * rep['valve_delay_s']:.2f} "
                     "ms")
    inertia = rep["inertia_1000kgm2"]
    lines.append(f"I(q) over the log's poses: {inertia['fitted_mean']:.4g} 1000 kg*m^2 "
                 f"(nominal {inertia['nominal_mean']:.4g}; fitted/nominal "
                 f"{inertia['fitted_over_nominal_min']:.3f}..."
                 f"{inertia['fitted_over_nominal_max']:.3f})")
    for q in rep["quality"].values():
        lines.append(f"{q['equation']}: RMS {q['rms']:.3g}, R^2 {q['r2']:.5f}; held out: RMS "
                     f"{q['rms_holdout']:.3g}, R^2 {q['r2_holdout']:.5f} ({q['windows']} "
                     "windows fitted)")
    for pr in rep.get("prediction", {}).get("logs", ()):
        lines.append(f"predicted on the last {rep['prediction']['holdout_s']:g} s of "
                     f"{Path(pr['log']).name} (not fitted): omega RMS "
                     f"{pr['rms_omega_rad_s']:.3g} rad/s (span {pr['omega_span_rad_s']:.3g}), "
                     f"P_L RMS {pr['rms_P_L_bar']:.3g} bar (span {pr['P_L_span_bar']:.3g})")
    return "\n".join(lines)


def _plots(result: Any, predictions: list[tuple[str, Any]], folder: Path) -> list[Path]:
    """residuals.png (each equation's residual per window) and, with a held-out tail,
    prediction.png (predicted against measured omega and P_L there, one column per log)."""
    from hil.commands import lab

    if not lab.installed("matplotlib"):
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(result.residuals), 1, figsize=(9, 7), sharex=True)
    for ax, (key, (t, r)) in zip(axes, result.residuals.items(), strict=True):
        ax.plot(t, r, ".", ms=2)
        ax.set_ylabel(f"{key} residual")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s] (the logs one after the other)")
    fig.suptitle("hil identify: residual per window (held-out windows included)")
    path = folder / "residuals.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out = [path]
    if predictions:
        fig, axes = plt.subplots(2, len(predictions), figsize=(6 * len(predictions), 6),
                                 squeeze=False, sharex="col")
        for col, (name, pr) in enumerate(predictions):
            for row, (meas, pred, label) in enumerate((
                    (pr.omega, pr.omega_pred, f"omega [rad/s] (RMS {pr.rms_omega:.2g})"),
                    (pr.P_L, pr.P_L_pred, f"P_L [bar] (RMS {pr.rms_P_L:.2g})"))):
                ax = axes[row][col]
                ax.plot(pr.t, meas, lw=0.8, label="measured")
                ax.plot(pr.t, pred, lw=1.2, label="predicted")
                ax.set_ylabel(label)
                ax.grid(True, alpha=0.3)
            axes[0][col].set_title(name, fontsize=9)
            axes[0][col].legend(loc="best", fontsize=8)
            axes[1][col].set_xlabel("t [s]")
        fig.suptitle("hil identify: the identified model on each log's held-out tail "
                     "(not fitted)")
        path = folder / "prediction.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out


def cmd_identify(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from hil.common.outputs import atomic_text, check_output_dir, check_output_file
    from hil.identify.logsignals import decode_log, log_signals
    from hil.identify.machinefile import write_machine
    from plant_emulator.identify import fit_with_delay, predict

    if args.dbc is None:
        from dbc import DEFAULT_DBC

        dbc_path = DEFAULT_DBC
    else:
        dbc_path = args.dbc
    check_output_file(args.out, "--out")
    if args.report is not None:
        check_output_dir(args.report, "--report")
    plant, nominal = _nominal(args)
    masses = payloads(args, nominal.m_L)
    logs = [decode_log(path, dbc_path) for path in args.log]
    from hil.can.dbc import load_cantools

    period = load_cantools(dbc_path).get_message_by_name("SWING_STATE").cycle_time / 1000.0

    def signals_for(d: float) -> list[Any]:
        return [dataclasses.replace(log_signals(lg, plant, period, d), m_L=m)
                for lg, m in zip(logs, masses, strict=True)]

    # the valve command's delay from its logged time to the valve: one period before to two
    # after, in half periods, then refined (plant_emulator.identify.fit_with_delay)
    delays = np.arange(-DELAY_SPAN_PERIODS[0], DELAY_SPAN_PERIODS[1] + 0.25, 0.5) * period
    result, delay = fit_with_delay(signals_for, nominal, delays, holdout_tail_s=args.holdout_s)
    signals = signals_for(delay)
    write_machine(args.out, result, nominal, " + ".join(p.name for p in args.log))
    rep = report_dict(result, nominal, signals, args.log)
    rep["valve_delay_s"] = delay
    predictions = []
    if args.holdout_s > 0:
        predictions = [(f"{path.name} ({m:g} t), last {args.holdout_s:g} s",
                        predict(result, nominal, sig, args.holdout_s))
                       for path, m, sig in zip(args.log, masses, signals, strict=True)]
        rep["prediction"] = {"holdout_s": args.holdout_s, "logs": [
            {"log": str(path), "rms_omega_rad_s": pr.rms_omega, "rms_P_L_bar": pr.rms_P_L,
             "omega_span_rad_s": float(np.ptp(pr.omega)), "P_L_span_bar": float(np.ptp(pr.P_L))}
            for path, (_, pr) in zip(args.log, predictions, strict=True)]}
    if args.report is not None:
        args.report.mkdir(parents=True, exist_ok=True)
        atomic_text(args.report / "identify.json", json.dumps(rep, indent=2) + "\n")
        _plots(result, predictions, args.report)
    if args.json:
        sys.stdout.write(json.dumps(rep, indent=2) + "\n")
    else:
        print(format_table(rep))
        print(f"machine file: {args.out}")
    return 0
