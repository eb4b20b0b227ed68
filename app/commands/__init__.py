"""Command modules of the `tdbm` CLI; each exposes ``register(cli: typer.Typer)``."""
