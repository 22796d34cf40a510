"""``msgnav-replay synth``."""

from __future__ import annotations

import click


@click.command()
def synth() -> None:
    """Generate a synthetic benchmark dataset. (not implemented yet)"""
    raise click.ClickException("not implemented yet")
