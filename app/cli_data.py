"""``agilesight data …``: the renderer's commands (render, flight) and the dataset tools."""

from __future__ import annotations

import argparse

from agilesight.app.cliutil import add_group, register_modules

__all__ = ["register"]

_PARTS = ("agilesight.app.cli_render", "agilesight.app.cli_data_tools", "agilesight.app.cli_label")


def register(sub: argparse._SubParsersAction) -> None:
    group = add_group(
        sub,
        "data",
        "render, check, augment, split, convert, annotate, show, pre-label, export and import datasets",
    )
    register_modules(group, _PARTS)
