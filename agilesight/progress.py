"""Progress bars on stderr (tqdm), for every long piece of work the library does: hidden when stderr is
not a terminal, unless forced."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

__all__ = ["progress", "progress_bar"]

T = TypeVar("T")


def progress(
    it: Iterable[T], desc: str, total: int | None = None, disable: bool | None = None
) -> Iterator[T]:
    """A tqdm progress bar on stderr (hidden when stderr is not a terminal, unless forced)."""
    from tqdm import tqdm  # here, not at the top: tqdm costs the command line's start-up 55 ms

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
