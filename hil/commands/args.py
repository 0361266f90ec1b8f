"""Command-line options shared by several ``hil`` subcommands (one definition each)."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
from collections.abc import Callable
from pathlib import Path

from controller.factory import CONTROLLER_KINDS
from plant_emulator.scenario import Scenario, load_scenario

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
    p.add_argument("--params", default="swing-hil",
                   help="controller parameter set name or TOML file (default: swing-hil)")


def add_plant_args(p: argparse.ArgumentParser) -> None:
    """``--scenario``, ``--sensors`` and ``--seed`` of a plant that runs on a bus."""
    p.add_argument("--scenario", default="paper-flat",
                   help="built-in scenario name or scenario TOML file (default paper-flat)")
    p.add_argument("--sensors", default="realistic",
                   help="sensor model: realistic (default), ideal, or scenario (as the file says)")
    p.add_argument("--seed", type=SEED, default=0, help="sensor noise seed (integer >= 0)")


def load_checked_scenario(name_or_path: str | Path, dbc: Path | None = None) -> Scenario:
    """The scenario, checked against what the DBC's frames can carry (hil.can.frames)."""
    from hil.can.codec import Codec
    from hil.can.frames import check_scenario_fits

    scenario = load_scenario(name_or_path)
    check_scenario_fits(scenario, Codec(dbc))
    return scenario


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (the loops then end cleanly)."""

    def handler(signum: int, _frame: object) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
