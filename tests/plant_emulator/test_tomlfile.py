"""A TOML file nested too deeply for the parser is one error naming the file, not a
RecursionError traceback (purekit/tomlfile.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.machine import MachineFileError, load_machine_truth
from plant_emulator.params import PlantParamsError, load_plant_params
from plant_emulator.scenario import ScenarioError, load_scenario

DEPTH = 100_000  # far beyond the interpreter's recursion limit


@pytest.mark.parametrize("value", ["[" * DEPTH + "]" * DEPTH,
                                   "{ a = " * DEPTH + "1" + " }" * DEPTH], ids=["array", "table"])
def test_deep_nesting_is_one_line_naming_the_file(value: str, tmp_path: Path) -> None:
    f = tmp_path / "deep.toml"
    f.write_text(f"x = {value}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: ") and "nested too deeply" in msg and "\n" not in msg
    with pytest.raises(PlantParamsError, match="nested too deeply"):
        load_plant_params(f)
    with pytest.raises(MachineFileError, match="nested too deeply"):
        load_machine_truth(f)
