"""docs/parameters.md and docs/scenarios.md keep step with the schemas: their generated key
tables are what tools/gen_reference_docs.py makes now, and every key a file may hold is named
in its reference."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from controller import params as cp
from plant_emulator import scenario as sc
from plant_emulator.sensors import PRESETS, SENSOR_FIELDS

REPO = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_reference_docs",
                                                  REPO / "tools" / "gen_reference_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_generated_tables_are_up_to_date() -> None:
    gen = _generator()
    for path in gen.DOCS.values():
        text = path.read_text()
        found = gen.blocks(text)
        assert found, f"{path}: no generated block"
        for name, body in found.items():
            assert body == gen.GENERATORS[name](), (
                f"{path}: the {name} table differs from the schema: run "
                "python tools/gen_reference_docs.py")


def test_every_parameter_key_is_in_the_reference() -> None:
    doc = (REPO / "docs" / "parameters.md").read_text()
    for section, key in cp._SCHEMA:
        row = f"| {f'[{section}]' if section else '(top)'} | `{key}` |"
        assert row in doc, f"docs/parameters.md has no row for {section}.{key}"
    assert "`base = " in doc and "relative to the file that names it" in doc
    for name in cp.PARAM_SETS:
        assert f"`{name}`" in doc


def test_every_scenario_key_and_sensor_preset_is_in_the_reference() -> None:
    doc = (REPO / "docs" / "scenarios.md").read_text()
    keys = [*sc._TOP_KEYS, *sc._OPERATOR_KEYS, *sc._INITIAL_KEYS, *SENSOR_FIELDS,
            *(k for ks in sc._LINK_KEYS.values() for k in ks), *sc._LINK_KEYS]
    for key in keys:
        assert f"`{key}`" in doc or f'`"{key}"`' in doc, f"docs/scenarios.md lacks {key}"
    for preset in PRESETS:
        assert f"**`{preset}`**" in doc, f"docs/scenarios.md lacks the preset {preset}"
    assert "relative path is taken from the scenario file's folder" in doc


def test_the_shipped_scenario_header_names_every_preset() -> None:
    head = (REPO / "plant_emulator" / "scenarios" / "paper-flat.toml").read_text()
    head = head.split("\nname = ", 1)[0]
    for preset in PRESETS:
        assert f'"{preset}"' in head
    for key in (*SENSOR_FIELDS, *sc.TRUTH_KEYS):
        assert key in head, key


def test_the_first_machine_guide_is_linked_and_covers_its_topics() -> None:
    assert "docs/first-machine.md" in (REPO / "README.md").read_text()
    assert "../docs/first-machine.md" in (REPO / "deploy" / "README.md").read_text()
    guide = (REPO / "docs" / "first-machine.md").read_text()
    for topic in ("CPU architecture and Python", "PREEMPT_RT", "isolcpus", "nohz_full",
                  "hil dbc busload --bitrate 250000", "E2E", "valve driver's contract",
                  "Watchdog", "Spring to neutral", "Hydraulics off first", "E-stop",
                  "Identify the machine's parameters", "Upgrade and rollback",
                  "deploy/aarch64-wheels.txt"):
        assert topic in guide, topic


def test_the_scenario_and_parameter_references_are_linked() -> None:
    readme = (REPO / "README.md").read_text()
    assert "docs/scenarios.md" in readme and "docs/parameters.md" in readme
