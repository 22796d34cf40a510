"""``msgnav-replay graph``."""

from __future__ import annotations

import click


@click.command()
def graph() -> None:
    """Build the scene graph over a replay and print its statistics. (not implemented yet)"""
    raise click.ClickException("not implemented yet")
