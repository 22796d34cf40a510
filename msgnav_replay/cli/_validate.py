"""``msgnav-replay validate``."""

from __future__ import annotations

import click


@click.command()
def validate() -> None:
    """Validate a dataset folder. (not implemented yet)"""
    raise click.ClickException("not implemented yet")
