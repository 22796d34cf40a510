"""``msgnav-replay datasets validate|synth``."""

from __future__ import annotations

import click


@click.group()
def datasets() -> None:
    """Check and generate replay datasets (format v1)."""
