"""``tdbm doctor``: is this installation the one the results were made with?

Checks that SUMO's five distributions, its binary and the loaded libsumo are one release, the
release the committed results were made with, and (in a checkout, where
``requirements/lock.txt`` exists) that every locked package is installed at its locked version.
Exit code 0 when all agree, 1 otherwise, each disagreement on a line of its own.
"""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

import typer

from app.commands.common import fail

__all__ = ["commands", "doctor_command", "lock_mismatches"]

commands = typer.Typer()

#: The lock of a checkout (absent in an installed wheel, where only SUMO is checked).
LOCK_FILE = Path(__file__).resolve().parents[2] / "requirements" / "lock.txt"
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s;#]+)")


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def lock_mismatches(lock: Path) -> list[str]:
    """``name: locked X, installed Y`` for every locked package installed at another version."""
    problems = []
    for line in lock.read_text().splitlines():
        m = _PIN.match(line.strip())
        if m is None:
            continue
        name, locked = m.group(1), m.group(2)
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = "missing"
        if have != locked:
            problems.append(f"{_canonical(name)}: locked {locked}, installed {have}")
    return problems


@commands.command("doctor")
def doctor_command() -> None:
    """Check that SUMO's parts are one release and the installed packages match the lock."""
    from analysis.simulation.release import EXPECTED_SUMO_RELEASE, installed_sumo_release

    found = installed_sumo_release()
    for part, release in found.parts().items():
        typer.echo(f"{part:16} {release or 'missing'}")
    problems = []
    if not found.consistent:
        problems.append(
            f"SUMO's parts are {len(found.releases())} releases ({found.describe()}): the "
            "binary and libsumo would simulate differently; run `make install`"
        )
    elif found.release != EXPECTED_SUMO_RELEASE:
        problems.append(
            f"SUMO {found.release or 'is missing'}; the committed results were made with "
            f"{EXPECTED_SUMO_RELEASE} (pyproject.toml's `sim` extra pins it)"
        )
    if LOCK_FILE.is_file():
        off_lock = lock_mismatches(LOCK_FILE)
        typer.echo(f"lock             {LOCK_FILE.name}: {len(off_lock)} package(s) off the lock")
        problems += [f"{p} (requirements/lock.txt; run `make install`)" for p in off_lock]
    for p in problems[:-1]:
        typer.echo(f"error: {p}", err=True)
    if problems:
        fail(problems[-1], code=1)
    typer.echo(f"ok: SUMO {found.release}, every locked package at its locked version")
