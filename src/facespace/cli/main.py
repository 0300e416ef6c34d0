"""The ``facespace`` command: parses arguments, calls the library, prints; no algorithms."""
from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings

from .. import __version__
from ..errors import FacespaceError
from ..io.atomic import output_group
from . import (batch, db, demo, evaluate_models, fit, groupwise, landmarks, model, motion,
               sequence, synth, template)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="facespace",
        description="Statistical analysis of static and dynamic 3D faces (millimetres; "
        "+x = subject's left, +y up, +z out of the face).")
    p.add_argument("--version", action="version", version=f"facespace {__version__}")
    p.add_argument("--debug", action="store_true",
                   help="print the full traceback of an unexpected error (also "
                   "FACESPACE_DEBUG=1)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in (demo, synth, model, template, db, fit, batch, landmarks, sequence, motion,
                evaluate_models, groupwise):
        mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; the error contract of the README.

    User errors (bad files, bad parameters, unwritable outputs, out of memory) print one line
    ``facespace: error: <file>: <problem>`` and return 2; an unexpected exception is a bug: one
    line asking for a report and status 1 (the traceback only with ``--debug``). The outputs of
    one command are written together or not at all (except batch commands, whose finished
    items are kept for resuming).
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get("FACESPACE_DEBUG") == "1"
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                if getattr(args, "incremental", False):
                    return int(args.func(args) or 0)
                with output_group():
                    return int(args.func(args) or 0)
            finally:
                _print_warnings(caught)
    except FacespaceError as e:
        _error(str(e))
        return 2
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        _error(f"{where}{e.strerror or type(e).__name__}")
        return 2
    except MemoryError:
        _error("out of memory (see the size limits in the README; reduce the input or the "
               "number of workers)")
        return 2
    except KeyboardInterrupt:
        print("facespace: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  (a bug: one line, the traceback on request)
        if debug:
            traceback.print_exc()
        _error(f"internal error ({type(e).__name__}: {' '.join(str(e).split())[:200]}); this "
               "is a bug, please report it" + ("" if debug else " (rerun with --debug for "
                                               "the traceback)"), prefix="facespace: bug:")
        return 1


def _error(message: str, prefix: str = "facespace: error:") -> None:
    """One line on stderr (newlines in messages from other libraries are folded)."""
    print(f"{prefix} {' '.join(message.split())}", file=sys.stderr)


def _print_warnings(caught) -> None:
    """The library's warnings, each message once, on stderr."""
    for msg in dict.fromkeys(str(w.message) for w in caught
                             if not issubclass(w.category, (DeprecationWarning,
                                                            PendingDeprecationWarning))):
        print(f"facespace: warning: {msg}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
