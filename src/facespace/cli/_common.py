"""Shared CLI helpers: progress bars, console output, JSON writing, given options."""
from __future__ import annotations

import argparse
import contextlib
import os
from typing import Callable, Iterable, Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..reports.summaries import Table as TableRows

from ..io.atomic import write_json  # noqa: F401  (re-exported for the commands)

console = Console(stderr=True, highlight=False)
out = Console(highlight=False)

#: Default of an option that overrides a library setting: absent from the parsed namespace
#: unless given, so the library's preset keeps its value (even where that value is ``None``).
UNSET = argparse.SUPPRESS


def given(a: argparse.Namespace, names: Iterable[str]) -> dict:
    """The options among ``names`` given on the command line (declared with
    ``default=UNSET`` and ``dest`` = the library's keyword), as keywords for the library."""
    return {k: getattr(a, k) for k in names if hasattr(a, k)}


@contextlib.contextmanager
def progress_bar() -> Iterator[Callable[[str, int, int], None]]:
    """Yield ``update(description, done, total)``; one bar per description."""
    bars: dict[str, int] = {}
    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                  console=console, transient=False, disable=os.environ.get("FACESPACE_QUIET")
                  == "1") as prog:
        def update(desc: str, done: int, total: int) -> None:
            if desc not in bars:
                bars[desc] = prog.add_task(desc, total=total)
            prog.update(bars[desc], completed=done, total=total)
        yield update


def simple(update: Callable[[str, int, int], None], desc: str) -> Callable[[int, int], None]:
    """Adapt a described progress callback to ``(done, total)``."""
    return lambda done, total: update(desc, done, total)



def print_table(table: TableRows) -> None:
    """Render a :class:`facespace.reports.summaries.Table` on standard output."""
    t = Table(title=table.title)
    for c in table.columns:
        t.add_column(c)
    for row in table.rows:
        t.add_row(*row)
    out.print(t)
