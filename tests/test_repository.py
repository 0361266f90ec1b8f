"""The repository keeps its promises to a new user: CI runs the README's test command verbatim,
and nothing points outside the clone (the specs live in docs/spec/)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: paths of the team's shared folder beside the clone (spelt in pieces so this file is clean)
OUTSIDE = tuple("/".join(parts) for parts in ((".." , "shared"), ("shared", "spec", ""),
                                              ("shared", "paper", "")))


def _quick_start_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", section, re.S)]


def test_the_quick_start_has_exactly_two_commands() -> None:
    commands = _quick_start_commands()
    assert len(commands) == 2, commands
    assert all("\n" not in c for c in commands), commands
    assert commands[1].endswith("-m pytest") and "'.[test]'" in commands[1]
    # the demo writes the paper's figures: matplotlib comes with the lab extra (pyproject.toml)
    assert commands[0].endswith("hil demo") and "'.[lab]'" in commands[0]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    ci_lines = (REPO / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands()[1] in ci_lines


def test_no_tracked_file_points_outside_the_clone() -> None:
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    bad = []
    for name in files:
        path = REPO / name
        if not path.is_file() or path.suffix in {".blf", ".png", ".parquet", ".mf4"}:
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        if any(m in text for m in OUTSIDE):
            bad.append(name)
    assert not bad, f"these files point to the shared folder outside the clone: {bad}"
