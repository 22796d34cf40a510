"""``msgnav-replay datasets validate|synth``."""

from __future__ import annotations

import click

from ._synth import synth
from ._validate import validate


@click.group()
def datasets() -> None:
    """Check and generate replay datasets (format v1)."""


datasets.add_command(validate)
datasets.add_command(synth)
