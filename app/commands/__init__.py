"""Command modules of the `tdbm` CLI; each exposes ``commands``, a ``typer.Typer`` that
:mod:`app.cli` adds."""
