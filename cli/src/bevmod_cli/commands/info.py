"""`bevmod info PATH`: what a KITTI raw root or a bevmod artifact holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.ui import out
from bevmod_core.describe import describe


def info(
    path: Annotated[
        Path, typer.Argument(help="A KITTI raw root (or drive folder), a labels .mcap, a flow .h5 or a checkpoint.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the description as JSON.")] = False,
) -> None:
    """Print what a KITTI raw root or a bevmod artifact holds: drives, frames, sensors, provenance."""
    description = describe(path)
    if as_json:
        out.print_json(json.dumps(description, default=str))
        return
    _print_tree(description)


def _print_tree(value: object, indent: int = 0) -> None:
    pad = "  " * indent
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, (dict, list)) and item:
                out.print(f"{pad}[bold]{key}[/]:", highlight=False)
                _print_tree(item, indent + 1)
            else:
                out.print(f"{pad}[bold]{key}[/]: {item}", highlight=False)
    elif isinstance(value, list):
        if all(not isinstance(v, (dict, list)) for v in value):
            out.print(f"{pad}{', '.join(map(str, value))}", highlight=False)
        else:
            for item in value:
                out.print(f"{pad}-", highlight=False)
                _print_tree(item, indent + 1)
    else:
        out.print(f"{pad}{value}", highlight=False)
