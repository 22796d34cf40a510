"""The ``msgnav-replay`` command: click groups over the stages (one module per command group)."""

from __future__ import annotations

import gc
import logging
import os
import sys

import click

from .. import __version__
from ._cache import cache
from ._datasets import datasets
from ._eval import EXIT_INTERRUPTED, eval_command
from ._graph import graph
from ._prompts import prompts
from ._runs import compare, report, score


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="msgnav-replay")
def main() -> None:
    """Offline, deterministic evaluation of MSGNav-style zero-shot navigation agents on recorded RGB-D."""


for command in (eval_command, score, report, compare, datasets, graph, prompts, cache):
    main.add_command(command)


def entrypoint() -> None:
    """Console-script entry point. Whatever is alive at exit is frozen out of the garbage collector's sight
    first (``gc.freeze``): with litellm and its pydantic models loaded, the collections of interpreter
    shutdown would otherwise walk half a million objects, about 2.5 s a process on a 2-core machine.

    An interrupted eval exits without interpreter teardown (``os._exit``, after flushing its output): the
    episodes it abandoned are still in their threads, inside native code of the HTTP stack, and tearing the
    interpreter down under them can abort the process ("terminate called without an active exception").
    What it wrote is on disk already; a kill -9 leaves no more behind, and ``--resume`` finishes either."""
    try:
        main()
    except SystemExit as exit_request:
        gc.freeze()
        if exit_request.code == EXIT_INTERRUPTED:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        raise
    gc.freeze()
