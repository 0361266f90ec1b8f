"""Rich progress bars and summary tables for long work (sweeps, batch runs, demos)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

console = Console(stderr=True)


@contextmanager
def progress_bar(description: str, enabled: bool = True) -> Iterator[Callable[[float], None]]:
    """Yield ``update(fraction)``; draws a bar on the terminal (nothing when not a TTY)."""
    if not enabled or not console.is_terminal:
        yield lambda _fraction: None
        return
    with Progress(
        TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(), console=console, transient=True,
    ) as prog:
        task = prog.add_task(description, total=1.0)
        yield lambda fraction: prog.update(task, completed=fraction)


def fmt(x: object) -> str:
    """Numbers for people: small magnitudes in scientific notation, others with 3-4 digits."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return escape(str(x))  # "[rad/s]" is text, not rich markup
    if isinstance(x, int):
        return str(x)
    if x != 0.0 and abs(x) < 0.01:
        return f"{x:.2e}"
    return f"{x:.4g}"


def summary_table(title: str, header: Sequence[str], rows: Sequence[Sequence[object]]) -> Table:
    table = Table(title=title)
    for k, h in enumerate(header):
        table.add_column(escape(h), justify="left" if k < 2 else "right", no_wrap=True)
    for r in rows:
        table.add_row(*[fmt(x) for x in r])
    return table


def print_table(table: Table) -> None:
    out = Console()
    if not out.is_terminal:  # files and pipes: wide enough for every column
        out = Console(width=160)
    out.print(table)
