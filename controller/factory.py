"""Build a swing controller by name: ``make_controller("arc" | "drc" | "pi", params)``.

A parameter set whose ``[noise]`` table turns measurement conditioning on
(``params.conditioned``) gives ARC-N (:mod:`controller.arc_n`) for ``"arc"`` and ``"drc"``:
the same law on the observer and filter outputs. Every other set gives today's classes.
"""

from __future__ import annotations

from controller.arc import ARCController
from controller.arc_n import ARCNController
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
        if params.conditioned:
            return ARCNController(params, machine)
        return ARCController(params, machine)
    if k == "drc":
        if params.conditioned:
            return ARCNController(params, machine, adapt=False)
        return DRCController(params, machine)
    if k == "pi":
        return PIController(params, machine)
    raise UnknownControllerError(
        f"unknown controller {kind!r}; allowed: {', '.join(CONTROLLER_KINDS)}"
    )
