"""The `tdbm` command line: one Typer app, each command group in its own module.

Each module under :mod:`app.commands` exposes ``register(cli)``; adding a command means adding
a module there and naming it in :data:`COMMAND_MODULES`.
"""

from __future__ import annotations

import importlib

import typer

COMMAND_MODULES = (
    "features",
    "traffic",
    "render",
    "survey",
    "fit",
    "navigate",
    "demo",
    "validate",
)

cli = typer.Typer(
    name="tdbm",
    help="TDBM platform: trajectory features, clips, survey, mapping and navigation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain help text: Rich markup would eat every unit in square brackets ("k [s]" printed
    # as "k ."), and plain help starts faster (Rich is not imported for it).
    rich_markup_mode=None,
)

for _name in COMMAND_MODULES:
    importlib.import_module(f"app.commands.{_name}").register(cli)


def main() -> None:
    cli()
