"""Rich progress bars and summary tables for long work (sweeps, batch runs, demos)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from rich.console import Console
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


def summary_table(title: str, header: Sequence[str], rows: Sequence[Sequence[object]]) -> Table:
    table = Table(title=title)
    for h in header:
        table.add_column(h, justify="right" if h not in ("scenario", "controller") else "left")
    for r in rows:
        table.add_row(*[f"{x:.3g}" if isinstance(x, float) else str(x) for x in r])
    return table


def print_table(table: Table) -> None:
    Console().print(table)
