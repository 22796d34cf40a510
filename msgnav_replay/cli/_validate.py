"""``msgnav-replay datasets validate DATASET``: check a dataset folder, exit 0 if valid, 2 otherwise."""

from __future__ import annotations

import sys

import click

from ..dataset import validate_dataset

EXIT_INVALID = 2


@click.command()
@click.argument("dataset", type=click.Path(file_okay=False, path_type=str))
@click.option("--quick", is_flag=True, help="Check images from their headers only, without decoding pixels.")
@click.option(
    "--max-per-kind",
    type=click.IntRange(min=1),
    default=20,
    show_default=True,
    help="Problems shown per file and field before '... and N more'.",
)
def validate(dataset: str, quick: bool, max_per_kind: int) -> None:
    """Validate the dataset folder DATASET (format v1): a summary, or one line per problem and exit 2."""
    try:
        report = validate_dataset(dataset, quick=quick)
    except Exception as error:  # a bug here must still end in one line, not a traceback
        click.echo(f"{dataset}: validation failed unexpectedly ({type(error).__name__}: {error})", err=True)
        sys.exit(EXIT_INVALID)
    if report.ok:
        click.echo("\n".join(report.summary_lines()))
        return
    click.echo("\n".join(report.problem_lines(max_per_kind)), err=True)
    click.echo(f"{dataset}: {len(report.problems)} problem(s) found in {report.seconds:.2f} s", err=True)
    sys.exit(EXIT_INVALID)
