"""Placeholder until this command group is written; registers nothing."""

import typer


def register(cli: typer.Typer) -> None:
    del cli
