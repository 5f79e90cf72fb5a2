"""The ``etnapatrol`` command. Each command group lives in ``cli/<group>.py`` and exposes
``register(subparsers)``; a handler returns an exit code. User errors (a bad map, parameter or
file) print one clear message on stderr and exit with status 2, never a traceback."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

# Command groups, in the order ``etnapatrol --help`` lists them.
GROUPS = ("maps", "baselines", "play", "train", "export", "reproduce")


class UserError(Exception):
    """An error in what the user asked for; its message says what is wrong and how to fix it."""


def one_line(message: object) -> str:
    """A message on one line: a wrapped library error (torch's unpickling errors span several
    lines) must not break the CLI's one-line promise."""
    return " ".join(str(message).split())


def comma_ints(n: int, what: str):
    """An argparse ``type``: ``n`` comma-separated whole numbers (``"14,7"``), with a message
    ``'<text>' is not <what>`` otherwise."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(v) for v in text.split(","))
            if len(values) != n:
                raise ValueError
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        return values

    return parse


def int_at_least(minimum: int):
    """An argparse ``type``: a whole number >= ``minimum``, with a message naming the problem."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a number >= {minimum}, got {value}")
        return value

    return parse


def output_file(path, flag: str) -> Path:
    """Check, before any work, that ``path`` (given with ``flag``) can be written: its folder exists
    and is writable, and it is not itself a folder. The folder is never made here: a typo in a path
    must not leave new folders behind (only ``train --out``, ``gridmap -o`` and the run folders are
    made, as their help says)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag} {path} is a folder; give a file name, e.g. {path / ('out' + (path.suffix or '.json'))}")
    folder = path.parent
    if not folder.exists():
        raise UserError(f"{flag} {path}: folder {folder} does not exist; make it first (mkdir -p {folder})")
    if not folder.is_dir():
        raise UserError(f"{flag} {path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UserError(f"{flag} {path}: cannot write there (permission denied); give another path")
    return path


def output_folder(path, flag: str) -> Path:
    """Check that the folder ``path`` (given with ``flag``) can be made or written: its nearest
    existing ancestor is a writable folder."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path} is a file; give a folder")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{flag} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK):
        raise UserError(f"{flag} {path}: cannot write in {existing} (permission denied); give another folder")
    return path


def add_map_changed(parser: argparse.ArgumentParser) -> None:
    """``--map-changed refuse|ok``: what to do with a run whose map on disk has changed since it trained."""
    parser.add_argument("--map-changed", choices=("refuse", "ok"), default="refuse",
                        help="a run whose map has changed on disk since it trained (its digest differs): "
                             "refuse (default) or ok (use the changed map)")


def os_error_line(exc: OSError) -> str:
    """An operating-system error as one line naming the file, not a traceback."""
    name = exc.filename if exc.filename is not None else ""
    return f"cannot use {name}: {exc.strerror or exc}" if name else one_line(exc)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (the problem and where to read the usage),
    not argparse's usage block followed by the message; the exit status stays 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="etnapatrol",
        description="Deep reinforcement learning of UAV patrolling over rescue areas (Mount Etna, Swiss Alps).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for group in GROUPS:
        try:
            module = importlib.import_module(f"etnapatrol.cli.{group}")
        except ModuleNotFoundError as exc:  # a group under construction must not break the others
            if exc.name != f"etnapatrol.cli.{group}":
                raise
            continue
        module.register(subparsers)
    return parser


def _version() -> str:
    from etnapatrol import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 0 if args.command is None else 2
    import warnings

    from etnapatrol.problem.maps import MapError, MapWarning

    shown: set[str] = set()

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        if text not in shown:  # a map read twice (the run's hash, then its env) warns once
            shown.add(text)
            print(f"etnapatrol {args.command}: warning: {text}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", MapWarning)
            warnings.showwarning = one_line_warning
            return int(args.handler(args) or 0)
    except (UserError, MapError, ValueError, TypeError, FileNotFoundError) as exc:
        # Library boundaries raise these with messages written for the user.
        print(f"etnapatrol {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # an unwritable target found only while writing: still one line
        print(f"etnapatrol {args.command}: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"etnapatrol {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
