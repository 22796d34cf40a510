"""The ``msgnav-replay`` command: click groups over the stages (one module per command group)."""

from __future__ import annotations

import click

from .. import __version__
from ._datasets import datasets


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="msgnav-replay")
def main() -> None:
    """Offline, deterministic evaluation of MSGNav-style zero-shot navigation agents on recorded RGB-D data."""


main.add_command(datasets)


def entrypoint() -> None:
    """Console-script entry point."""
    main()
