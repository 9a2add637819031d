"""`bevmod info PATH`: what a KITTI raw root or a bevmod artifact holds; `--verify`: which of its parts are damaged."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from bevmod_cli.ui import out
from bevmod_core.describe import describe
from bevmod_core.verify import verify


def info(
    path: Annotated[
        Path,
        typer.Argument(
            help="A KITTI raw root (or drive folder), a labels .mcap, a flow .h5 or a checkpoint; with --verify, "
            "also a run, report or demo folder."
        ),
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the description as JSON.")] = False,
    check: Annotated[
        bool,
        typer.Option(
            "--verify",
            help="Read every chunk, field and tensor of the artifact (or of every artifact in the folder) and say "
            "which are damaged; exit 1 when any is.",
        ),
    ] = False,
) -> None:
    """Print what a KITTI raw root or a bevmod artifact holds: drives, frames, sensors, provenance."""
    if check:
        _verify(path, as_json)
        return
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


def _verify(path: Path, as_json: bool) -> None:
    results = verify(path)
    damaged = [r for r in results if not r.intact]
    if as_json:
        rows = [{"path": str(r.path), "kind": r.kind, "checked": r.checked, "damage": r.damage} for r in results]
        out.print_json(json.dumps(rows))
    else:
        for r in results:
            if r.intact:
                out.print(f"[green]intact[/]   {escape(str(r.path))} ({r.kind}: {r.checked})", highlight=False)
            for line in r.damage:
                out.print(f"[bold red]damaged[/]  {escape(str(r.path))} ({r.kind}): {escape(line)}", highlight=False)
        out.print(f"{len(damaged)} of {len(results)} artifacts damaged", highlight=False)
    if damaged:
        raise typer.Exit(1)
