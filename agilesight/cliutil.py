"""Small helpers every command's CLI module shares (cheap to import)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from agilesight.errors import UsageError
from agilesight.fileio import json_dumps

__all__ = [
    "register_modules",
    "add_group",
    "add_json_arg",
    "emit_json",
    "progress",
    "require_file",
    "require_dir",
]

T = TypeVar("T")


def register_modules(sub: argparse._SubParsersAction, names: Iterable[str]) -> None:
    """Call ``register(sub)`` of each module in ``names``; a module that does not exist (a
    command group not built yet) is skipped, any other import error is raised."""
    import importlib

    for name in names:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(sub)


def add_group(sub: argparse._SubParsersAction, name: str, help: str) -> argparse._SubParsersAction:
    """Add a command group (``agilesight NAME SUBCOMMAND``) and return its subparsers."""
    p = sub.add_parser(name, help=help, description=help)
    p.set_defaults(group_parser=p)
    return p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")


def add_json_arg(p: argparse.ArgumentParser) -> None:
    """``--json [FILE]``: machine-readable results on stdout, or into FILE."""
    p.add_argument(
        "--json",
        nargs="?",
        const="-",
        default=None,
        metavar="FILE",
        help="print the results as JSON (to FILE if given, else to stdout instead of the table)",
    )


def emit_json(args: argparse.Namespace, result: dict[str, Any]) -> bool:
    """Write ``result`` as JSON if ``--json`` was given; returns True when it went to stdout."""
    dest = getattr(args, "json", None)
    if dest is None:
        return False
    text = json_dumps(result)
    if dest == "-":
        print(text)
        return True
    from agilesight.fileio import atomic_write_text

    atomic_write_text(dest, text + "\n")
    return False


def progress(
    it: Iterable[T], desc: str, total: int | None = None, disable: bool | None = None
) -> Iterator[T]:
    """A tqdm progress bar on stderr (hidden when stderr is not a terminal, unless forced)."""
    from tqdm import tqdm

    if disable is None:
        disable = not sys.stderr.isatty()
    return iter(tqdm(it, desc=desc, total=total, disable=disable, dynamic_ncols=True, leave=False))


def progress_bar(total: int, desc: str, initial: int = 0, disable: bool | None = None) -> Any:
    """A manually updated tqdm bar on stderr (``bar.update(n)``; hidden when stderr is not a
    terminal, unless forced)."""
    from tqdm import tqdm

    if disable is None:
        disable = not sys.stderr.isatty()
    return tqdm(total=total, initial=initial, desc=desc, disable=disable, dynamic_ncols=True, leave=False)


def require_file(path: str | Path, what: str = "file") -> Path:
    """Path of an existing file, or a one-line UsageError naming it."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: {what} not found" if not p.exists() else f"{p}: not a file")
    return p


def require_dir(path: str | Path, what: str = "directory") -> Path:
    """Path of an existing directory, or a one-line UsageError naming it."""
    p = Path(path)
    if not p.is_dir():
        raise UsageError(f"{p}: {what} not found" if not p.exists() else f"{p}: not a directory")
    return p
