"""The one command line entry point, ``agilesight``.

Layered as evo's: a cheap argparse parser (each command group registers itself from a small
``cli`` module that imports nothing heavy) → ``run(args) -> int`` → one typed library function.
Known errors (:class:`~agilesight.errors.AgilesightError`) print as one line and exit with 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from agilesight import __version__
from agilesight.app.cliutil import register_modules
from agilesight.errors import AgilesightError

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Command groups in DESIGN.md order: (module with ``register(subparsers)``).
COMMAND_MODULES: tuple[str, ...] = (
    "agilesight.app.cli_demo",
    "agilesight.app.cli_calib",
    "agilesight.app.cli_data",
    "agilesight.app.cli_vision",
    "agilesight.app.cli_track",
    "agilesight.app.cli_eval",
    "agilesight.app.cli_view",
    "agilesight.app.cli_policy",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="agilesight",
        description="Perception toolkit for agile drones: fisheye cameras, keypoint datasets, "
        "detector, pose, EKF tracking, mocap evaluation and rerun views.",
        epilog="Run 'agilesight COMMAND --help' for the examples of each command.",
    )
    parser.add_argument("--version", action="version", version=f"agilesight {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    register_modules(sub, COMMAND_MODULES)
    return parser


#: Exit status when the reader of stdout went away (128 + SIGPIPE, as a shell reports it).
EXIT_BROKEN_PIPE = 141


def main(argv: Sequence[str] | None = None) -> int:
    try:
        try:
            return _main(argv)
        finally:
            sys.stdout.flush()
    except BrokenPipeError:
        # stdout's reader (``| head``) closed the pipe: point stdout at devnull so that the
        # interpreter's final flush does not fail again, and exit quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        # A group without a subcommand: show that group's help.
        (getattr(args, "group_parser", None) or parser).print_help()
        return 0 if args.command is None else 2
    try:
        return int(func(args) or 0)
    except AgilesightError as e:
        print(f"agilesight: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("agilesight: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
