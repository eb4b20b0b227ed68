"""What every command shares: one-line errors instead of tracebacks, and TTY-only progress.

Every command module is imported whenever ``tdbm`` starts (Typer builds the whole command tree
even for ``tdbm --help``), so command modules import only the standard library, ``typer``,
``app.commands.common`` and light modules (:mod:`analysis.keys`, :mod:`analysis.errors`, the
:mod:`app.services` modules that load their libraries inside their functions) at top level;
numpy, pandas, scipy and the rest load inside the command that needs them
(``tests/app/test_cli_startup.py`` checks it).
"""

from __future__ import annotations

import errno
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, NoReturn, TypeVar

import typer

from analysis.errors import TdbmError

if TYPE_CHECKING:
    import socket

__all__ = ["cli_errors", "fail", "listen_or_fail", "progress"]

T = TypeVar("T")


def warn(message: str) -> None:
    """One warning line on stderr (a service's ``warn`` callback)."""
    typer.echo(f"warning: {message}", err=True)


def fail(message: str, *, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


@contextmanager
def cli_errors() -> Iterator[None]:
    """Turn the library's errors into one line on stderr and a non-zero exit."""
    try:
        yield
    # TdbmError: every error of the tree (analysis.errors imports nothing heavy); ValueError:
    # the argument checks of the library that are not (yet) InputErrors.
    except (TdbmError, ValueError, FileNotFoundError, PermissionError) as exc:
        fail(str(exc))


def listen_or_fail(host: str, port: int) -> socket.socket:
    """The listening socket a server command will serve on (:func:`app.server.listen_on`), or
    a one-line error and exit 1 when it cannot have it. Called before the command does any
    other work, so a taken port costs nothing and nothing talks to the program holding it."""
    from app.server import listen_on

    try:
        return listen_on(host, port)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            fail(f"port {port} is in use by another program: choose another with --port", code=1)
        fail(
            f"cannot listen on {host}:{port} ({exc.strerror or exc}): check --host and --port",
            code=1,
        )


def progress(items: Iterable[T], *, total: int, description: str) -> Iterator[T]:
    """Iterate with a progress bar on a terminal; silently when stderr is not a TTY (logs)."""
    if not sys.stderr.isatty():
        yield from items
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)
