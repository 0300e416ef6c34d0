"""The ``facespace`` command: parses arguments, calls the library, prints; no algorithms."""
from __future__ import annotations

import argparse
import os
import sys
import warnings

from .. import __version__
from ..errors import FacespaceError
from . import batch, db, demo, evaluate_models, fit, landmarks, model, motion, sequence, synth


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="facespace",
        description="Statistical analysis of static and dynamic 3D faces (millimetres; "
        "+x = subject's left, +y up, +z out of the face).")
    p.add_argument("--version", action="version", version=f"facespace {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in (demo, synth, model, db, fit, batch, landmarks, sequence, motion, evaluate_models):
        mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return int(args.func(args) or 0)
            finally:
                _print_warnings(caught)
    except FacespaceError as e:
        print(f"facespace: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as e:
        print(f"facespace: error: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    except MemoryError:
        print("facespace: error: out of memory", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("facespace: interrupted", file=sys.stderr)
        return 130


def _print_warnings(caught) -> None:
    """The library's warnings, each message once, on stderr."""
    for msg in dict.fromkeys(str(w.message) for w in caught
                             if not issubclass(w.category, (DeprecationWarning,
                                                            PendingDeprecationWarning))):
        print(f"facespace: warning: {msg}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
