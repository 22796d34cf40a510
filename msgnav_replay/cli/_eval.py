"""``msgnav-replay eval|score|report|compare``."""

from __future__ import annotations

import click


@click.command("eval")
def eval_command() -> None:
    """Replay a dataset and run MSGNav on it (not implemented yet)."""
    raise click.ClickException("not implemented yet")


@click.command()
def score() -> None:
    """Recompute metrics from a run folder (not implemented yet)."""
    raise click.ClickException("not implemented yet")


@click.command()
def report() -> None:
    """Rebuild a run's report.html (not implemented yet)."""
    raise click.ClickException("not implemented yet")


@click.command()
def compare() -> None:
    """Compare two runs (not implemented yet)."""
    raise click.ClickException("not implemented yet")
