"""The ``msgnav-replay`` command: click groups over the stages (one module per command group).

A command's module is imported only when that command runs (or its own ``--help`` is asked for), so that
``msgnav-replay --help`` and a command's mistakes answer without the imports of the others (pyarrow, cv2,
pydantic's models of the run log); the listing's one-line helps are kept here for that reason
(``tests/test_startup.py`` checks that each is its command's own)."""

from __future__ import annotations

import gc
import importlib
import logging
import os
import sys

import click

from .. import __version__

COMMANDS: dict[str, tuple[str, str, str]] = {
    "eval": ("._eval", "eval_command", "Replay DATASET and run MSGNav on it."),
    "score": (
        "._runs",
        "score",
        "Recompute the metrics of RUN_DIR from its own records (no VLM); writes nothing unless --write.",
    ),
    "report": (
        "._runs",
        "report",
        "Rebuild the report of RUN_DIR: report.html (the index) and its folder report/ (a page per episode).",
    ),
    "compare": (
        "._runs",
        "compare",
        "Compare RUN_B (and more runs) with RUN_A: paired differences with 95 % intervals and verdicts.",
    ),
    "datasets": ("._datasets", "datasets", "Check, generate and import replay datasets (format v1)."),
    "graph": (
        "._graph",
        "graph",
        "Build the scene graph of a scene of DATASET over a replay and print its statistics.",
    ),
    "prompts": ("._prompts", "prompts", "Check, show and benchmark what MSGNav sends to the VLM."),
    "cache": ("._cache", "cache", "Inspect and manage the VLM reply cache."),
}
"""Command name: (module, attribute, its help's first sentence, which the listing shows)."""


class LazyGroup(click.Group):
    """A group whose commands are imported on first use (:data:`COMMANDS`)."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module, attribute, _ = COMMANDS[cmd_name]
        return getattr(importlib.import_module(module, __name__), attribute)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """As click's, from :data:`COMMANDS` rather than the commands themselves."""
        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(len(name) for name in names)
        listed = (click.Command(name, help=COMMANDS[name][2]) for name in names)
        rows = [(command.name, command.get_short_help_str(limit)) for command in listed]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="msgnav-replay")
def main() -> None:
    """Offline, deterministic evaluation of MSGNav-style zero-shot navigation agents on recorded RGB-D."""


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
        eval_module = sys.modules.get(f"{__name__}._eval")  # only eval is interrupted so
        if eval_module is not None and exit_request.code == eval_module.EXIT_INTERRUPTED:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(eval_module.EXIT_INTERRUPTED)
        raise
    gc.freeze()
