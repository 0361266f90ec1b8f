"""Every numeric setting of every shipped config file is finite and inside a stated range, or
refused with one message naming the file and the key (issue: ``stale_cycles = nan`` switched
the stale-input safety off). Each key of each file is tried with NaN, inf, 1e308 and -1.

Which keys may legitimately be negative is written down here by hand (a slope, an angle, a
signed parameter bound, ``cpu = -1`` for "not pinned"); every other key must refuse -1.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

from controller.model import MACHINE_FILE as NOMINAL_MACHINE_FILE
from controller.model import ModelDataError, load_machine
from controller.params import PARAM_SETS, ControllerParamsError, load_controller_params
from hil.runs.verdict import DEFAULT_BOUNDS_FILE, BoundsError, load_bounds
from hil.service.config import DEFAULT_SERVICE_CONFIG, ConfigError, load_service_config
from plant_emulator.machine import MACHINE_FILE, MachineFileError, load_machine_truth
from plant_emulator.params import PARAMS_FILE, PlantParamsError, load_plant_params
from plant_emulator.scenario import SCENARIO_DIR, ScenarioError, load_scenario
from tests.tomlwrite import dumps, numeric_keys, with_value

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

HOSTILE = (float("nan"), float("inf"), 1e308, -1.0)

#: (file, loader, error type, keys that accept -1 (path prefixes))
FILES: dict[str, tuple[Path, Any, type[Exception], tuple[tuple[str, ...], ...]]] = {
    "service": (DEFAULT_SERVICE_CONFIG, load_service_config, ConfigError,
                (("realtime", "cpu"), ("plausibility", "p_min_bar"),
                 ("j1939", "identity_number"))),
    "controller": (PARAM_SETS["arc-paper"], load_controller_params, ControllerParamsError,
                   tuple(("bounds", b, str(i)) for b in ("beta_min", "beta_max")
                         for i in (1, 3, 5))),
    "plant": (PARAMS_FILE, load_plant_params, PlantParamsError,
              (("motion", "slope_deg"), ("initial", "theta_rad"), ("initial", "omega_rad_s"),
               ("initial", "x_v"), ("initial", "v_v_per_s"))),
    "scenario": (SCENARIO_DIR / "paper-flat.toml", load_scenario, ScenarioError,
                 (("slope_deg",), ("links", "q0_deg"), ("links", "amplitude_deg"),
                  ("initial", "theta_rad"), ("initial", "omega_rad_s"),
                  *(("operator", "points", str(i), "1") for i in range(8)))),
    "machine": (MACHINE_FILE, load_machine_truth, MachineFileError,
                (("inertia",), ("gravity", "A_1000kgm"), ("gravity", "B_m"),
                 ("gravity", "cos_theta_const_1000kgm"), ("gravity", "cos_theta_per_mL_m"))),
    "bounds": (DEFAULT_BOUNDS_FILE, lambda path: load_bounds("paper-flat", path), BoundsError,
               ()),
    "nominal machine": (NOMINAL_MACHINE_FILE, load_machine, ModelDataError,
                        (("inertia",), ("gravity", "A_1000kgm"), ("gravity", "B_m"),
                         ("gravity", "cos_theta_const_1000kgm"),
                         ("gravity", "cos_theta_per_mL_m"))),
}


def _cases() -> list[Any]:
    out = []
    for name, (path, _loader, _err, _neg) in FILES.items():
        data = tomllib.loads(path.read_text())
        for key in numeric_keys(data):
            if name.endswith("machine") and key[-1] != "0" and len(key) == 4:
                continue  # a term's factor string, not a number
            for v in HOSTILE:
                out.append(pytest.param(name, key, v, id=f"{name}:{'.'.join(key)}={v:g}"))
    return out


def _negative_ok(name: str, key: tuple[str, ...]) -> bool:
    return any(key[: len(prefix)] == prefix for prefix in FILES[name][3])


def test_the_cases_cover_every_file_and_many_keys() -> None:
    names = {c.values[0] for c in _cases()}
    assert names == set(FILES)
    assert len(_cases()) > 4 * 150


@pytest.mark.parametrize(("name", "key", "value"), _cases())
def test_hostile_number(name: str, key: tuple[str, ...], value: float, tmp_path: Path) -> None:
    path, loader, error, _ = FILES[name]
    data = with_value(tomllib.loads(path.read_text()), key, value)
    bad = tmp_path / path.name
    bad.write_text(dumps(data))
    refused = value != -1.0 or not _negative_ok(name, key)
    if refused:
        with pytest.raises(error) as info:
            loader(bad)
        msg = str(info.value)
        assert str(bad) in msg and "\n" not in msg, msg
        named = key[1] if len(key) > 1 else key[0]  # the key itself, not only its section
        assert named in msg, (key, msg)
    else:
        loader(bad)


def test_nan_stale_limit_cannot_switch_the_safety_off(tmp_path: Path) -> None:
    bad = tmp_path / "service.toml"
    bad.write_text("[fault_policy]\nstale_cycles = nan\n")
    with pytest.raises(ConfigError, match=r"fault_policy\.stale_cycles"):
        load_service_config(bad)
    from hil.service.service import ServiceConfig

    with pytest.raises(ConfigError, match="stale_cycles"):
        ServiceConfig(stale_cycles=float("nan"))
    with pytest.raises(ConfigError, match="hold_time_s"):
        ServiceConfig(hold_time_s=float("inf"))
