"""``msgnav-replay prompts``."""

from __future__ import annotations

import click


@click.command()
def prompts() -> None:
    """Render prompts without calling a model. (not implemented yet)"""
    raise click.ClickException("not implemented yet")
