"""Small helpers every command's CLI module shares (cheap to import)."""

from __future__ import annotations

import argparse
import importlib
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from agilesight.errors import UsageError
from agilesight.fileio import atomic_write_text, json_dumps

__all__ = [
    "register_modules",
    "add_group",
    "add_json_arg",
    "emit_json",
    "require_file",
    "require_dir",
    "add_overwrite_arg",
    "prepare_out_dir",
]


def register_modules(sub: argparse._SubParsersAction, names: Iterable[str]) -> None:
    """Call ``register(sub)`` of each module in ``names`` (imported here: the parser imports only
    the command modules, which import their libraries when a command runs)."""
    for name in names:
        importlib.import_module(name).register(sub)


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
    atomic_write_text(dest, text + "\n")
    return False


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


def add_overwrite_arg(p: argparse.ArgumentParser, what: str = "--out") -> None:
    """``--overwrite``: let the command empty a non-empty output folder (see :func:`prepare_out_dir`)."""
    p.add_argument(
        "--overwrite",
        action="store_true",
        help=f"if the {what} folder is not empty, delete what it holds first (default: refuse)",
    )


def prepare_out_dir(
    path: str | Path,
    option: str = "--out",
    overwrite: bool = False,
    resume: bool | None = None,
    inputs: Iterable[str | Path] = (),
) -> Path:
    """Check an output folder before a command does any work; returns its path (not created).

    A missing or empty folder is fine. A non-empty one is refused (one-line UsageError naming
    the folder and the options) unless ``resume`` is True (the command continues what is there)
    or ``overwrite`` is True (everything in it is deleted now, so no stale file survives).
    ``resume`` None means the command cannot resume. A non-empty folder that is or holds one of
    ``inputs`` is refused even with ``overwrite``, as are the working directory, the home folder
    and a git repository.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{p}: {option} must be a folder, and this is a file")
    if overwrite and resume:
        raise UsageError("--overwrite and --resume exclude each other")
    if not p.is_dir() or not any(p.iterdir()) or resume:
        return p
    rp = p.resolve()
    for i in inputs:
        g = Path(i).resolve()
        if g == rp:
            raise UsageError(f"{p}: output is the source; choose another {option}")
        if rp in g.parents:
            raise UsageError(f"{p}: {option} holds the input {i}; choose another folder")
    if not overwrite:
        hint = "--resume to continue it, --overwrite to replace it" if resume is not None else "--overwrite"
        raise UsageError(f"{p}: {option} folder is not empty (pass {hint}, or choose another folder)")
    for g in (Path.cwd().resolve(), Path.home().resolve()):
        if g == rp or rp in g.parents:
            raise UsageError(f"{p}: --overwrite would delete {g}; choose another {option} folder")
    if (rp / ".git").exists():
        raise UsageError(f"{p}: holds a git repository; --overwrite will not empty it")
    for child in sorted(rp.iterdir()):
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    return p
