"""The key tables of docs/parameters.md and docs/scenarios.md, generated from the schemas.

``python tools/gen_reference_docs.py`` rewrites every block between
``<!-- generated: NAME -->`` and ``<!-- end generated -->`` in those two files;
``tests/test_reference_docs.py`` fails when a block differs from what this script makes (a key
added to a schema without its row, a range changed without the doc).

Sources: controller/params.py ``_SCHEMA`` and ``RULES`` (every key of a parameter file, its
type and range), the shipped sets' values, the comments of ``arc-paper.toml`` and of
:class:`~controller.params.ControllerParams` (meaning and unit); plant_emulator/sensors.py
``PRESETS`` and ``SENSOR_RULES`` (the scenario's ``[sensors]`` table); plant_emulator/scenario.py
``TRUTH_KEYS``; controller/model.py ``HYDRAULIC_KEYS`` and controller/nominal.py
``FIELD_SOURCES`` (a machine file's friction and hydraulics, ``--model FILE``).
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from controller import params as cp  # noqa: E402
from plant_emulator import scenario as sc  # noqa: E402
from plant_emulator import sensors  # noqa: E402

DOCS = {"parameters": REPO / "docs" / "parameters.md", "scenarios": REPO / "docs" / "scenarios.md"}
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)",
                   re.S)


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").strip()


def _toml_comments(path: Path) -> dict[tuple[str, str], str]:
    """``(section, key) -> inline comment`` of a parameter file."""
    out: dict[tuple[str, str], str] = {}
    section = ""
    for line in path.read_text().splitlines():
        m = re.match(r"\s*\[(\w+)\]", line)
        if m:
            section = m.group(1)
            continue
        m = re.match(r"\s*(\w+)\s*=\s*[^#]*#\s*(.*)", line)
        if m:
            out[(section, m.group(1))] = m.group(2).strip()
    return out


def _field_comments() -> dict[str, str]:
    """``field -> its #: comment`` in :class:`ControllerParams` (the line's own, or the
    comment lines just above it)."""
    out: dict[str, str] = {}
    above: list[str] = []
    for line in inspect.getsource(cp.ControllerParams).splitlines():
        s = line.strip()
        if s.startswith("#:"):
            above.append(s[2:].strip())
            continue
        m = re.match(r"(\w+): [^=#]+(?:=[^#]*)?(?:#:\s*(.*))?$", s)
        if m:
            text = m.group(2) or " ".join(above)
            if text:
                out[m.group(1)] = text
        above = [] if not s.startswith("#") else above
    return out


#: meanings the files' comments do not give in one line
MEANINGS = {
    "name": "the set's name: results, telemetry and the status are labelled with it",
    "description": "one line saying what the set is for",
    "beta_min": "lower bounds of the 6 parameters beta of eq. (23) (assumption A3)",
    "beta_max": "upper bounds of the 6 parameters beta (assumption A3)",
    "pi_anti_windup": ("'conditional': stop integrating while the output saturates and the "
                       "error pushes further; 'none'"),
}


def _meaning(text: str) -> str:
    """A comment cut at its line end: complete or nothing."""
    return text if text.count("(") == text.count(")") else ""


def parameters_table() -> str:
    """Every key of a controller parameter file: section, key, what it accepts, the default of
    an optional key, its value in the shipped sets, its meaning."""
    paper = cp.load_controller_params(cp.PAPER_SET)
    arcn = cp.load_controller_params(cp.DEFAULT_SET)
    comments = _toml_comments(cp.PARAM_SETS[cp.PAPER_SET])
    fields = _field_comments()
    defaults = {f.name: f.default for f in dataclasses.fields(cp.ControllerParams)}
    lines = ["| table | key | accepts | default | arc-paper | arc-n | meaning |",
             "|---|---|---|---|---|---|---|"]
    for (section, key), (field, _, _) in cp._SCHEMA.items():
        optional = (section, key) in cp._OPTIONAL
        default = _fmt(defaults[field]) if optional else "required"
        meaning = (MEANINGS.get(field) or _meaning(comments.get((section, key), ""))
                   or fields.get(field, ""))
        table = f"[{section}]" if section else "(top)"
        lines.append(f"| {table} | `{key}` | {_cell(cp.describe_field(field))} | {default} | "
                     f"{_cell(_fmt(getattr(paper, field)))} | {_cell(_fmt(getattr(arcn, field)))}"
                     f" | {_cell(meaning)} |")
    return "\n".join(lines) + "\n"


def sensor_table() -> str:
    """Every field of a scenario's ``[sensors]`` table: its range and each preset's value."""
    names = list(sensors.PRESETS)
    unit = {f.name: (f.metadata.get("unit") if f.metadata else None)
            for f in dataclasses.fields(sensors.SensorConfig)}
    comments = {}
    for line in inspect.getsource(sensors.SensorConfig).splitlines():
        m = re.match(r"\s*(\w+): float = [^#]*#:\s*(.*)", line)
        if m:
            comments[m.group(1)] = m.group(2)
    head = "| key | accepts | " + " | ".join(f"`{n}`" for n in names) + " | meaning |"
    lines = [head, "|---|---|" + "---|" * len(names) + "---|"]
    for f in sensors.SENSOR_FIELDS:
        vals = " | ".join(_fmt(getattr(sensors.PRESETS[n], f)) for n in names)
        lines.append(f"| `{f}` | {sensors.SENSOR_RULES[f].describe()} | {vals} | "
                     f"{_cell(comments.get(f, unit.get(f) or ''))} |")
    return "\n".join(lines) + "\n"


def truth_table() -> str:
    """The scenario keys that mean the campaign's dimensions."""
    meaning = {"payload_1000kg": "true payload m_L [1000 kg] (the same as `m_L_1000kg`)",
               "beta_e_scale": "true bulk modulus / plant_emulator/params.toml's [-]",
               "inertia_scale": "every I_c and I_cb coefficient of the machine times this [-]"}
    lines = ["| key | accepts | default | meaning |", "|---|---|---|---|"]
    defaults = {"payload_1000kg": "params.toml's m_L", "beta_e_scale": "1 (params.toml's)",
                "inertia_scale": "1"}
    for k, rule in sc.TRUTH_KEYS.items():
        lines.append(f"| `{k}` | {rule.describe()} | {defaults[k]} | {meaning[k]} |")
    return "\n".join(lines) + "\n"


def model_table() -> str:
    """The friction and hydraulics keys of a machine file (``--model FILE``): what each
    accepts, its Table 2 value and the parameter set fields it sets (controller/nominal.py)."""
    from controller.model import HYDRAULIC_KEYS
    from controller.nominal import FIELD_SOURCES, table2_model

    paper = cp.load_controller_params(cp.PAPER_SET)
    arcn = cp.load_controller_params(cp.DEFAULT_SET)
    table2 = table2_model().values
    lines = ["| table | key | accepts | Table 2 | sets the field (arc-paper, arc-n) |",
             "|---|---|---|---|---|"]
    for (section, key), rule in HYDRAULIC_KEYS.items():
        used = [f"`{f}` ({_fmt(getattr(paper, f))}, {_fmt(getattr(arcn, f))})"
                for f, (_, uses, _) in FIELD_SOURCES.items() if rule.field in uses]
        lines.append(f"| [{section}] | `{key}` | {_cell(rule.describe())} | "
                     f"{_fmt(table2[rule.field])} | {_cell(', '.join(used))} |")
    return "\n".join(lines) + "\n"


GENERATORS: dict[str, Callable[[], str]] = {
    "parameter-keys": parameters_table,
    "model-keys": model_table,
    "sensor-keys": sensor_table,
    "truth-keys": truth_table,
}


def render(text: str) -> str:
    """``text`` with every generated block made anew."""
    def sub(m: re.Match[str]) -> str:
        return m.group(1) + GENERATORS[m.group("name")]() + m.group(4)

    return BLOCK.sub(sub, text)


def blocks(text: str) -> dict[str, str]:
    """The generated blocks of ``text``: name -> body."""
    return {m.group("name"): m.group("body") for m in BLOCK.finditer(text)}


def main() -> int:
    for path in DOCS.values():
        path.write_text(render(path.read_text()))
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
