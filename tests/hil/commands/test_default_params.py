"""Every command that runs a controller defaults to the default parameter set (ARC-N); the
paper's ARC is always one ``--params arc-paper`` away."""

from __future__ import annotations

import pytest

from controller.params import DEFAULT_SET, load_controller_params
from hil.cli import build_parser
from hil.deploy.gateway import GatewayConfig

#: command line -> the options it needs besides --params
COMMANDS = {
    "simulate": [],
    "sweep": ["--param", "w_p", "--values", "1e-8"],
    "campaign": ["--samples", "1", "--seed", "0", "--out", "x"],
    "tune": [],
    "controller": [],
    "demo": [],
    "replay": [],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_params_defaults_to_arc_n(command: str) -> None:
    args = build_parser(command).parse_args([command, *COMMANDS[command]])
    # hil controller leaves it to its configuration (--config), whose default is the same
    params = args.params or (GatewayConfig().params if command == "controller" else None)
    assert params == DEFAULT_SET == "arc-n"
    assert load_controller_params(params).conditioned  # ARC-N's conditioning is on
    paper = build_parser(command).parse_args([command, *COMMANDS[command], "--params",
                                               "arc-paper"])
    assert not load_controller_params(paper.params).conditioned


def test_compare_without_options_leaves_the_rows_to_its_default() -> None:
    """compare's --params is unset by default: its default rows are ARC-N and the paper's
    ARC, DRC and PI (tests/hil/commands/test_demo_cli.py runs them)."""
    args = build_parser("compare").parse_args(["compare"])
    assert args.params is None and args.controller is None
