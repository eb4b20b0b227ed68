"""The `tdbm` command line: one Typer app, each command group in its own module.

Each module under :mod:`app.commands` exposes ``commands``, a :class:`typer.Typer` holding its
commands (module-level functions) and command groups; adding a command means adding a module
there and naming it in :data:`COMMAND_MODULES`. The commands parse their options, call a
function of :mod:`app.services` and print what it returns.
"""

from __future__ import annotations

import importlib
import os

import typer

# numpy asks the kernel for transparent huge pages for every large array. Where the kernel then
# compacts memory on the first touch (THP defrag "madvise", as on this project's machines), that
# cost `tdbm features` 0.3–0.7 s of system time per million rows: more than huge pages save a
# process that lives a few seconds. Set before any command imports numpy; the environment wins.
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

COMMAND_MODULES = (
    "features",
    "traffic",
    "render",
    "survey",
    "fit",
    "navigate",
    "demo",
    "validate",
    "study",
    "doctor",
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

_modules = [importlib.import_module(f"app.commands.{name}").commands for name in COMMAND_MODULES]
# Every module's commands, then every module's groups: `tdbm --help` lists the plain commands
# first, in module order, and the groups (db, clips, validate, study) after them.
for _commands in _modules:
    cli.registered_commands += _commands.registered_commands
for _commands in _modules:
    cli.registered_groups += _commands.registered_groups


def main() -> None:
    cli()
