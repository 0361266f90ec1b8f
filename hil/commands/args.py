"""Command-line options shared by several ``hil`` subcommands (one definition each)."""

from __future__ import annotations

import argparse
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from controller.factory import CONTROLLER_KINDS
from controller.params import DEFAULT_SET
from hil.telemetry.zenoh_config import DEFAULT_MACHINE_ID, MODES, ZenohOptions
from plant_emulator.scenario import Scenario, load_scenario

if TYPE_CHECKING:  # pragma: no cover
    from controller.nominal import NominalModel
    from hil.telemetry.publisher import PlantTruthPublisher
    from hil.telemetry.service import ServiceTelemetry
# (the telemetry service, and with it the CAN stack and Zenoh, is imported only by the
# functions that start telemetry: a batch command such as hil simulate never loads them)

log = logging.getLogger("hil")


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           integer: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    NaN, inf and values outside the range are refused with one line that says what is
    allowed (argparse prints it as a usage error, exit 2), never a traceback.
    """
    kind = "an integer" if integer else "a finite number"
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:d}" if integer else f"<= {hi:g}")
    want = kind + (" " + " and ".join(parts) if parts else "")

    def convert(text: str) -> float:
        try:
            value: float = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        below = lo is not None and (value < lo or (lo_open and value == lo))
        if not math.isfinite(value) or below or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return value

    convert.__name__ = "integer" if integer else "number"  # argparse names it in messages
    return convert


#: common argparse types
SEED = number(0, 2**32 - 1, integer=True)  #: a random seed (numpy wants >= 0)
SECONDS = number(0.0, 1e7, lo_open=True)  #: a positive duration [s] (at most ~4 months)
SECONDS0 = number(0.0, 1e7)  #: a duration [s] that may be 0
PLANT_DT = number(1e-6, 0.01)  #: plant RK4 step [s]
COUNT = number(1, 2**31 - 1, integer=True)  #: a positive count


def _machine_id(text: str) -> str:
    """An argparse ``type``: a machine id by the one rule of every place an id enters
    (:data:`hil.telemetry.record.MACHINE_ID_PATTERN`; a usage error naming it otherwise)."""
    from hil.telemetry.record import MACHINE_ID_RULE, is_machine_id

    if not is_machine_id(text):
        raise argparse.ArgumentTypeError(f"got {text!r}: use {MACHINE_ID_RULE}")
    return text


_machine_id.__name__ = "machine id"  # argparse names it in messages
MACHINE_ID = _machine_id  #: a machine id (argparse type)


def add_bus_args(p: argparse.ArgumentParser, default_interface: str = "socketcan",
                 default_channel: str = "vcan0") -> None:
    """``--interface``, ``--channel``, ``--dbc``, ``--log-level``."""
    p.add_argument("--interface", default=default_interface,
                   help=f"python-can interface: socketcan, virtual, remote, ... "
                   f"(default {default_interface})")
    p.add_argument("--channel", default=default_channel,
                   help=f"python-can channel (default {default_channel}; remote: HOST:PORT)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the shipped one)")
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING (default INFO)")


def add_controller_args(p: argparse.ArgumentParser) -> None:
    """``--controller`` and ``--params``."""
    p.add_argument("--controller", choices=CONTROLLER_KINDS, default="arc",
                   help="control law (default arc)")
    p.add_argument("--params", default=DEFAULT_SET,
                   help=f"controller parameter set name or TOML file (default: {DEFAULT_SET})")


#: ``--model``'s help, one text for every command that takes it
MODEL_HELP = ("the controller's nominal model: a machine file in "
              "controller/params/machine_table2.toml's format (what hil identify LOG --out "
              "machine.toml writes): its inertia polynomials, friction and hydraulics replace "
              "Table 2's in the controller only; the plant keeps the scenario's machine "
              "(default: Table 2; docs/identification.md)")


def add_model_arg(p: argparse.ArgumentParser, help_more: str = "") -> None:
    """``--model FILE``: the controller's nominal model (:func:`load_model`)."""
    p.add_argument("--model", type=Path, default=None, metavar="FILE",
                   help=MODEL_HELP + help_more)


def load_model(path: Path | None) -> NominalModel | None:
    """``--model FILE`` loaded and checked (a bad file: one line naming it and the key),
    None when not given (Table 2)."""
    from controller.nominal import load_nominal_model

    return load_nominal_model(path) if path is not None else None


def model_text(model: NominalModel | None) -> str:
    """The model in a summary line: ``model Table 2 (machine_table2.toml)`` or ``model
    machine.toml sha256 0123456789ab``."""
    from controller.nominal import table2_model

    return f"model {(model or table2_model()).label}"


def add_plant_args(p: argparse.ArgumentParser) -> None:
    """``--scenario``, ``--sensors`` and ``--seed`` of a plant that runs on a bus."""
    p.add_argument("--scenario", default="paper-flat",
                   help="built-in scenario name or scenario TOML file (default paper-flat)")
    p.add_argument("--sensors", default=SENSORS_DEFAULT,
                   help="sensor model: scenario (the file's [sensors], the default, as hil "
                   "simulate and hil compare), or a preset in its place: ideal, realistic, "
                   "machine (machine-grade noise and pump ripple)")
    p.add_argument("--seed", type=SEED, default=0, help="sensor noise seed (integer >= 0)")


#: the ``--sensors`` default of every command that runs the plant (hil demo, hil emulator,
#: hil simulate, hil compare): the scenario file's own ``[sensors]``, so one scenario gives
#: comparable figures on every command; a preset is one ``--sensors`` away, and every
#: summary says which sensors ran (:func:`sensors_label`)
SENSORS_DEFAULT = "scenario"


def add_batch_loop_args(p: argparse.ArgumentParser) -> None:
    """``--sensors``, ``--seed`` and ``--delay-ms`` of a batch closed loop (``hil simulate``,
    ``hil compare``; one definition for both). Read ``--delay-ms`` back with
    :func:`delay_seconds`."""
    from plant_emulator.sensors import PRESETS

    p.add_argument("--sensors", default=SENSORS_DEFAULT, choices=(SENSORS_DEFAULT, *PRESETS),
                   help="sensor model: the scenario's [sensors] (default) or a preset in its "
                   "place (machine: machine-grade noise and pump ripple)")
    p.add_argument("--seed", type=SEED, default=0,
                   help="sensor noise seed (integer >= 0; default 0)")
    p.add_argument("--delay-ms", type=number(0.0, 1000.0), default=0.0, metavar="MS",
                   help="hold each valve command back MS ms after its sample (0..1000, a "
                   "multiple of --plant-dt; more than one period means several commands in "
                   "flight): the loop delay of a real bus, for delay-margin studies (default 0)")


class LoopDelayError(ValueError):
    """``--delay-ms`` is not a whole number of plant steps (one line naming both options)."""

    user_error = True


def delay_seconds(delay_ms: float, plant_dt_s: float) -> float:
    """``--delay-ms`` in seconds, checked to be a whole number of plant steps of
    ``plant_dt_s`` [s] (the loop applies a command at a plant step)."""
    steps = delay_ms * 1e-3 / plant_dt_s
    if abs(steps - round(steps)) > 1e-9:
        raise LoopDelayError(f"--delay-ms {delay_ms:g}: must be a multiple of --plant-dt "
                             f"({plant_dt_s * 1e3:g} ms)")
    return delay_ms * 1e-3


def sensors_label(choice: str, scenario: Scenario) -> str:
    """Which sensors a run used, in words for a summary: the preset's name, or for the
    scenario's own ``[sensors]`` ``scenario (PRESET)`` when they equal a preset, else
    ``scenario (own values)``."""
    if choice != SENSORS_DEFAULT:
        return choice
    from plant_emulator.sensors import PRESETS

    same = [name for name, cfg in PRESETS.items() if cfg == scenario.sensors]
    return f"{SENSORS_DEFAULT} ({same[0] if same else 'own values'})"


def params_text(arg: str, name: str) -> str:
    """``--params arg`` (loaded as the set ``name``) in words for a summary: the set's name,
    and for a file its path as well (a file based on a shipped set may keep that set's
    name)."""
    from controller.params import set_file

    return name if set_file(arg) is not None else f"{name} from {arg}"


def load_checked_scenario(name_or_path: str | Path, dbc: Path | None = None) -> Scenario:
    """The scenario, checked against what the DBC's frames can carry (hil.can.frames)."""
    from hil.can.codec import Codec
    from hil.can.frames import check_scenario_fits

    scenario = load_scenario(name_or_path)
    codec = Codec(dbc)
    check_scenario_fits(scenario, codec)
    from hil.faults.plan import plant_side_plan

    plant_side_plan(scenario, (), codec)  # its [[faults]], checked at start-up
    return scenario


def add_fault_args(parser: argparse.ArgumentParser) -> None:
    """``--fault KIND[:TARGET]@START+DURATION[=PARAM]`` (repeatable; hil/faults/plan.py)."""
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault on the plant's side, e.g. drop:SWING_STATE@2+0.05, "
                        "stuck:omega@2+0.2, payload@3+5=2 (repeatable; with the scenario's "
                        "[[faults]]; docs/faults.md lists every kind)")




# -- Zenoh and telemetry options (the library takes ZenohOptions, never a namespace) ----------

def add_zenoh_arguments(
    parser: argparse.ArgumentParser, *, short_aliases: bool = False
) -> None:
    """Add ``--zenoh-config``, ``--zenoh-mode``, ``--zenoh-connect``, ``--zenoh-listen``.

    With ``short_aliases`` (the ``hil telemetry`` tools) ``--connect``/``--listen``/``--mode``
    are accepted as well. Read the result back with :func:`options_from_args`.
    """
    group = parser.add_argument_group("zenoh")
    group.add_argument("--zenoh-config", dest="zenoh_config", type=Path, metavar="FILE",
                       help="Zenoh JSON5 config file (Zenoh's own format; multicast scouting "
                            "is always forced off)")
    mode_flags = ["--zenoh-mode", "--mode"] if short_aliases else ["--zenoh-mode"]
    group.add_argument(*mode_flags, dest="zenoh_mode", choices=MODES, default=None,
                       help="Zenoh mode (overrides the file)")
    c_flags = ["--zenoh-connect", "--connect"] if short_aliases else ["--zenoh-connect"]
    group.add_argument(*c_flags, dest="zenoh_connect", action="append", default=None,
                       metavar="ENDPOINT",
                       help="connect to ENDPOINT, e.g. tcp/127.0.0.1:7447 (repeatable; "
                            "replaces the file's connect endpoints)")
    l_flags = ["--zenoh-listen", "--listen"] if short_aliases else ["--zenoh-listen"]
    group.add_argument(*l_flags, dest="zenoh_listen", action="append", default=None,
                       metavar="ENDPOINT",
                       help="listen on ENDPOINT, e.g. tcp/127.0.0.1:7447 (repeatable; "
                            "replaces the file's listen endpoints)")


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    """The :class:`ZenohOptions` of a namespace filled by :func:`add_zenoh_arguments`."""
    return ZenohOptions(
        config_file=getattr(args, "zenoh_config", None),
        mode=getattr(args, "zenoh_mode", None),
        connect=tuple(getattr(args, "zenoh_connect", None) or ()),
        listen=tuple(getattr(args, "zenoh_listen", None) or ()),
    )


def add_telemetry_arguments(p: argparse.ArgumentParser, default_on: bool) -> None:
    add_zenoh_arguments(p)
    p.add_argument("--machine-id", type=MACHINE_ID, default=DEFAULT_MACHINE_ID,
                   help=f"key prefix swing-hil/<machine-id>/... (default {DEFAULT_MACHINE_ID})")
    if default_on:
        p.add_argument("--no-telemetry", dest="telemetry", action="store_false",
                       help="do not publish telemetry over Zenoh")
    else:
        p.add_argument("--telemetry", dest="telemetry", action="store_true",
                       help="publish telemetry over Zenoh (implied by --zenoh-* options)")


def wants_telemetry(args: argparse.Namespace) -> bool:
    o = options_from_args(args)
    return bool(getattr(args, "telemetry", False) or o.config_file or o.connect or o.listen)


def telemetry_from_args(args: argparse.Namespace, enabled: bool,
                        fallback_listen: str | None = None) -> tuple[ServiceTelemetry, str]:
    """:func:`hil.telemetry.service.service_telemetry` for a parsed command line."""
    from hil.telemetry.service import service_telemetry

    return service_telemetry(options_from_args(args), args.machine_id, enabled,
                             fallback_listen=fallback_listen)


def truth_publisher_from_args(args: argparse.Namespace) -> PlantTruthPublisher | None:
    """The emulator's truth publisher when a --zenoh-* option or --telemetry asks for one."""
    if not wants_telemetry(args):
        return None
    from hil.telemetry.service import truth_publisher

    return truth_publisher(options_from_args(args), args.machine_id)
