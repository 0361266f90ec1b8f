"""A campaign's request: ranges and controllers parsed and checked, the grid and sample
count, the default box, a built-in scenario by name."""

from __future__ import annotations

import pytest

from hil.sim.campaign_spec import (
    DEFAULT_BOX,
    DIMENSIONS,
    CampaignError,
    make_spec,
    parse_controllers,
    parse_range,
    spec_json,
)
from hil.sim.campaign_variants import context
from plant_emulator.scenario import SCENARIO_DIR


@pytest.mark.parametrize(("dim", "text", "want"), [
    ("payload_1000kg", "5:1", "LO must be <= HI"),
    ("payload_1000kg", "-1:2", "outside [0, 100]"),
    ("beta_e_scale", "nan:1", "outside (0, 100]"),
    ("beta_e_scale", "0:1", "outside (0, 100]"),
    ("slope_deg", "-90:10", "outside (-90, 90)"),
    ("delay_ms", "0:inf", "outside [0, 1000]"),
    ("sigma_omega", "a:b", "expected LO:HI"),
    ("sigma_p_bar", "1:2:3", "expected LO:HI"),
])
def test_bad_ranges_name_the_option(dim: str, text: str, want: str) -> None:
    with pytest.raises(CampaignError) as exc:
        parse_range(dim, text)
    assert DIMENSIONS[dim].option in str(exc.value) and want in str(exc.value)
    assert exc.value.user_error


def test_ranges_and_controllers_parse() -> None:
    assert parse_range("slope_deg", "-10:10") == (-10.0, 10.0)
    assert parse_range("delay_ms", "4.5") == (4.5, 4.5)
    assert parse_controllers("ARC, pi") == ("arc", "pi")
    for bad in ("arc,foo", "", "arc,arc"):
        with pytest.raises(CampaignError, match="--controller"):
            parse_controllers(bad)


def test_spec_checks_grid_and_samples() -> None:
    with pytest.raises(CampaignError, match="--grid"):
        make_spec(3, 0, {"payload_1000kg": (0.0, 1.0)}, grid=("payload_1000kg", "delay_ms"))
    with pytest.raises(CampaignError, match="--samples"):
        make_spec(0, 0, {})
    spec = make_spec(4, 0, {"payload_1000kg": (0.0, 1.0), "delay_ms": (0.0, 2.0)},
                     grid=("payload_1000kg", "delay_ms"))
    assert spec.n_variants == 16


def test_default_box_when_no_range_is_given() -> None:
    assert make_spec(2, 0, {}).ranges == DEFAULT_BOX



def test_builtin_scenario_name_is_accepted() -> None:
    assert (SCENARIO_DIR / "paper-flat.toml").is_file()
    spec = make_spec(1, 0, {"payload_1000kg": (3.0, 3.0)}, scenario="paper-flat")
    assert spec.scenario_digest and context(spec_json(spec)).scenario.duration_s == 10.0
