"""Shared CLI helpers: progress bars, console output, JSON writing, given options."""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
from typing import Callable, Iterable, Iterator, Mapping, Sequence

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


_FLAG_TYPES = {"float": float, "int": int, "str": str}


def option_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup,
                 options_class: type, helps: Mapping[str, str],
                 choices: Mapping[str, Sequence[str]] | None = None,
                 flags: Mapping[str, str] | None = None) -> None:
    """Declare ``--field-name`` flags for the fields of an options dataclass named in
    ``helps`` (``dest`` the field, type its annotation's — ``float``, ``int`` or ``str``,
    optionally ``| None`` — ``default=UNSET``; each help ends with the class's default), so
    ``options_class(**given(a, helps))`` builds the options. ``flags`` renames a field's flag
    (e.g. ``{"max_distance_mm": "--max-distance"}``); ``parser`` may be an argument group."""
    defaults = options_class()
    annotations = {f.name: str(f.type).removesuffix(" | None")
                   for f in dataclasses.fields(options_class)}
    for name, text in helps.items():
        value = getattr(defaults, name)
        kind = {"choices": tuple(choices[name])} if choices and name in choices \
            else {"type": _FLAG_TYPES.get(annotations[name], type(value))}
        shown = "none" if value is None else f"{value:g}" if isinstance(value, float) \
            else value
        flag = (flags or {}).get(name, "--" + name.replace("_", "-"))
        parser.add_argument(flag, dest=name, default=UNSET, help=f"{text} (default {shown})",
                            **kind)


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
