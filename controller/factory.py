"""Build a swing controller by name: ``make_controller("arc" | "drc" | "pi", params)``."""

from __future__ import annotations

from controller.arc import ARCController
from controller.baselines import DRCController, PIController
from controller.model import MachineModel
from controller.params import ControllerParams
from controller.types import SwingController

CONTROLLER_KINDS = ("arc", "drc", "pi")


class UnknownControllerError(ValueError):
    """The requested controller kind does not exist."""

    user_error = True


def make_controller(
    kind: str, params: ControllerParams, machine: MachineModel | None = None
) -> SwingController:
    """Construct an ARC, DRC or PI controller from a parameter set (call ``reset`` next)."""
    k = kind.strip().lower()
    if k == "arc":
        return ARCController(params, machine)
    if k == "drc":
        return DRCController(params, machine)
    if k == "pi":
        return PIController(params, machine)
    raise UnknownControllerError(
        f"unknown controller {kind!r}; allowed: {', '.join(CONTROLLER_KINDS)}"
    )
