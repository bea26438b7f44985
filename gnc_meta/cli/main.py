"""The gnc-meta command line: the app, built from the command modules (each a typer app of
its own commands, merged here; none imports this module)."""

from __future__ import annotations

import typer

import gnc_meta
from gnc_meta.cli import exp3, exp6, reproduce, rows, show
from gnc_meta.cli.common import console

app = typer.Typer(
    help="Reproduce the tables of Gaudet, Linares & Furfaro, 'Adaptive Guidance and Integrated "
         "Navigation with Reinforcement Meta-Learning', then change one thing and see what moves.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)


def _version(value: bool):
    if value:
        console.print(f"gnc-meta {gnc_meta.__version__}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the version and exit.")):
    """gnc-meta: experiment runner for adaptive guidance with reinforcement meta-learning."""


for module in (show, rows, exp3, exp6, reproduce):  # list first in --help, then the row commands
    app.add_typer(module.commands)
