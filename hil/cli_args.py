"""Command-line options shared by several ``hil`` subcommands (one definition each)."""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path

from controller.factory import CONTROLLER_KINDS

log = logging.getLogger("hil")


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
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (the loops then end cleanly)."""

    def handler(signum: int, _frame: object) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
