"""``msgnav-replay cache``."""

from __future__ import annotations

import click


@click.command()
def cache() -> None:
    """Inspect and manage the VLM reply cache. (not implemented yet)"""
    raise click.ClickException("not implemented yet")
