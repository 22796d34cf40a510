"""Log records of a run printed above its progress bar, from this process and from its worker processes.

The bar redraws its line in place; a record written to the same stream glues onto it and the bar's
next redraw wraps. :func:`logs_above_progress_bar` prints each record through ``tqdm.write`` (tqdm's
``logging_redirect_tqdm``), which clears the bar, prints the line and redraws the bar below it. Spawned
worker processes start with no logging set up, so :func:`forwarded_worker_logs` gives each of them a
``QueueHandler`` and re-emits their records in this process, through the same handlers. A record made
while a thread replays a subtask (:func:`replaying`) names the episode and the subtask, in this process
or a worker's.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from logging.handlers import QueueHandler, QueueListener
from multiprocessing.context import BaseContext
from multiprocessing.queues import Queue

from tqdm.contrib.logging import logging_redirect_tqdm

LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"

_SUBTASK: ContextVar[str | None] = ContextVar("subtask", default=None)
"""'episode E subtask I' while this thread replays that subtask."""


@contextmanager
def replaying(episode_id: str, subtask_index: int) -> Iterator[None]:
    """Within the block, this thread's log records belong to that subtask."""
    token = _SUBTASK.set(f"episode {episode_id} subtask {subtask_index}")
    try:
        yield
    finally:
        _SUBTASK.reset(token)


def _mark_subtask(record: logging.LogRecord) -> bool:
    """Handler filter (a worker's, before its record is pickled): the subtask its thread replays."""
    if getattr(record, "subtask", None) is None:
        record.subtask = _SUBTASK.get()
    return True


class _SubtaskFormatter(logging.Formatter):
    """LOG_FORMAT with ``[episode E subtask I]`` after the level, for a record made during a subtask."""

    def format(self, record: logging.LogRecord) -> str:
        _mark_subtask(record)
        line = super().format(record)
        if record.subtask is None:
            return line
        return line.replace(record.levelname, f"{record.levelname} [{record.subtask}]", 1)


@contextmanager
def logs_above_progress_bar(level: int = logging.WARNING) -> Iterator[None]:
    """Within the block, records at ``level`` and above go to stderr through ``tqdm.write``."""
    root = logging.getLogger()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_SubtaskFormatter(LOG_FORMAT))
    previous_level = root.level
    root.addHandler(handler)
    root.setLevel(level)
    try:
        with logging_redirect_tqdm(loggers=[root]):
            yield
    finally:
        root.removeHandler(handler)
        root.setLevel(previous_level)


class _Reemit(logging.Handler):
    """Hands a worker's record to the logger of the same name here (and so to this process's handlers)."""

    def emit(self, record: logging.LogRecord) -> None:
        logging.getLogger(record.name).handle(record)


def _log_to_queue(queue: Queue, level: int) -> None:
    """Worker initializer: every record at ``level`` and above goes to ``queue``."""
    root = logging.getLogger()
    handler = QueueHandler(queue)
    handler.addFilter(_mark_subtask)
    root.handlers[:] = [handler]
    root.setLevel(level)


@contextmanager
def forwarded_worker_logs(context: BaseContext) -> Iterator[tuple[Callable[..., None], tuple]]:
    """``(initializer, initargs)`` for a process pool of ``context`` whose workers' records are re-emitted
    here, at this process's level, until the block ends (end it after the pool has shut down)."""
    queue = context.Queue()
    listener = QueueListener(queue, _Reemit())
    listener.start()
    try:
        yield _log_to_queue, (queue, logging.getLogger().getEffectiveLevel())
    finally:
        listener.stop()
