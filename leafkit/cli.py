"""``leafkit <command>``: the command-line front of the library.

Each command lives in its own module under :mod:`leafkit.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a handler
``func(args) -> int``.  Handlers import heavy libraries (torch, open3d,
cadquery) inside themselves so that ``leafkit --help`` stays fast.

Every :class:`~leafkit.errors.LeafkitError` becomes one line on stderr and exit
status 2; argparse usage errors also exit 2.  No traceback is shown for bad
input (set ``LEAFKIT_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import json
import os
import pkgutil
import sys
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

from leafkit import __version__
from leafkit.errors import LeafkitError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports an unknown option as one leafkit line, exit 2."""

    def error(self, message: str) -> None:  # pragma: no cover - exercised through main()
        # one line, like every other bad input (the usage block is one --help away)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="leafkit", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"leafkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    import leafkit.commands as commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"leafkit.commands.{info.name}")
        module.register(sub)
    return parser


def print_json(obj: Any) -> None:
    """Print ``obj`` as JSON on stdout (numpy values allowed)."""
    from leafkit.fsutil import _json_default

    json.dump(obj, sys.stdout, indent=2, default=_json_default)
    sys.stdout.write("\n")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        with _one_line_warnings(args.command):
            return int(args.func(args) or 0)
    except LeafkitError as exc:
        if os.environ.get("LEAFKIT_DEBUG"):
            raise
        print(f"leafkit {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"leafkit {args.command}: interrupted", file=sys.stderr)
        return 130
    except (FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        # a path of the wrong kind that a command did not check itself: one line, not a traceback
        if os.environ.get("LEAFKIT_DEBUG"):
            raise
        where = f": {exc.filename}" if exc.filename else ""
        print(f"leafkit {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into `head` and closed early
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:
        # a read-only or full disk under a write a command did not wrap itself: one line, not a traceback
        if exc.errno not in _DISK_ERRNOS or os.environ.get("LEAFKIT_DEBUG"):
            raise
        where = f": {exc.filename}" if exc.filename else ""
        print(f"leafkit {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_USAGE


@contextlib.contextmanager
def _one_line_warnings(command: str) -> Iterator[None]:
    """leafkit's own warnings as one line each, ``leafkit CMD: warning: ...``, each message once
    (a check that runs per statistic would otherwise print its source line five times); other
    libraries' warnings are shown as Python shows them."""
    package = os.path.dirname(os.path.abspath(__file__))
    seen: set[str] = set()
    original = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not os.path.abspath(filename).startswith(package + os.sep):
            return original(message, category, filename, lineno, file, line)
        text = str(message)
        if text not in seen:
            seen.add(text)
            print(f"leafkit {command}: warning: {text}", file=sys.stderr)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = original


#: errors of the disk, not of leafkit, that the CLI reports in one line
_DISK_ERRNOS = frozenset({errno.EROFS, errno.ENOSPC, errno.EDQUOT})


def entry() -> None:  # console script
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    entry()
