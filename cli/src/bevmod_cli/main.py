"""The `bevmod` app: a table of commands, each in its own module under `commands/`."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from rich.markup import escape

from bevmod_cli.commands import chain, export, flow, info, label, predict, synth, train
from bevmod_cli.commands import eval as eval_command
from bevmod_cli.ui import err, out
from bevmod_core.errors import BevmodError
from bevmod_core.provenance import versions
from bevmod_core.workers import user_error_from_worker

app = typer.Typer(
    name="bevmod",
    help="Moving-object detection in bird's-eye view from one camera (BEV-MODNet, Rashed et al., ITSC 2021).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
app.command("info")(info.info)
app.command("label")(label.label)
app.command("flow")(flow.flow)
app.command("synth")(synth.synth)
app.command("train")(train.train)
app.command("eval")(eval_command.eval_checkpoints)
app.command("demo")(chain.demo)
app.command("reproduce")(chain.reproduce)
app.command("predict")(predict.predict)
app.command("export")(export.export)


@app.callback(invoke_without_command=True)
def _root(
    version: Annotated[bool, typer.Option("--version", help="Print the version and exit.", is_eager=True)] = False,
) -> None:
    if version:
        found = versions()
        parts = sorted(
            (name, v) for name, v in found.items() if name.startswith("bevmod-") and v != found.get("bevmod")
        )
        out.print(f"bevmod {found.get('bevmod', 'unknown')}", highlight=False)
        for name, v in parts:  # a package installed at another version than the command: say which
            out.print(f"  {name} {v}", highlight=False)
        raise typer.Exit()


def main() -> None:
    """Entry point: user errors are one line and exit 1; bugs keep their traceback."""
    try:
        app(standalone_mode=True)
    except BevmodError as exc:
        exc = user_error_from_worker(exc)  # one raised in a DataLoader worker: its own line, not its traceback
        err.print(f"[bold red]error:[/] {escape(exc.one_line())}", highlight=False)
        sys.exit(1)
