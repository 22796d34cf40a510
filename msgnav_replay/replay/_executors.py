"""How a run's episodes are spread over workers: N episodes in flight (``--concurrency``) on P workers
(``--workers``), worker i keeping ``N // P`` of them in progress (one more for the first ``N % P``).

A worker (:mod:`._workers`) is a pool of threads: the first in the driver's own process, the others in
spawned processes (the CPU side of MSGNav, perception, graph building and VVD, then runs on P cores while
the VLM calls of all N episodes wait together), or Ray actors on a cluster (:mod:`._ray`). The driver
hands the episodes out longest first (by the stations their recorded routes visit): the longest episode,
whose VLM calls run one after another, is the floor of the run's wall time and starts at once. Every
outcome comes back to the driver, which alone writes the run folder.

The run's :class:`RequestLedger` (rpm, tpm, Retry-After pauses, cost) lives with the driver: worker
processes reach it through a :class:`LedgerServer`.
"""

from __future__ import annotations

import queue
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from typing import Protocol

from ..config import ReplayMode
from ..dataset import Episode
from ..processes import worker_context
from ..vlm import (
    CacheMissError,
    LedgerServer,
    LedgerStatus,
    RequestLedger,
    RequestLimits,
    VLMUnrecoverableError,
)
from ._logs import forwarded_worker_logs
from ._workers import (
    EpisodeFailure,
    EpisodeOutcome,
    EpisodeStopped,
    EpisodeWorker,
    RunSetup,
    SubtaskDone,
    process_main,
    serve_slots,
)

COLLECT_TIMEOUT_S = 0.5
"""How often the driver looks up from waiting (progress bar, live cost)."""


def worker_slots(concurrency: int, workers: int) -> list[int]:
    """Episodes in progress per worker: N over P as evenly as can be, N // P + (1 if i < N % P else 0)."""
    return [concurrency // workers + (1 if index < concurrency % workers else 0) for index in range(workers)]


def episode_work(episode: Episode, mode: ReplayMode) -> int:
    """How long an episode runs, for the order: stations on its recorded routes in route mode (a subtask
    without a route counts 1), its subtasks in explore mode."""
    if mode == "route":
        return sum(len(subtask.route or ()) or 1 for subtask in episode.subtasks)
    return len(episode.subtasks)


def longest_first(episodes: Sequence[Episode], mode: ReplayMode) -> list[Episode]:
    """The episodes by ``episode_work``, longest first; ties keep the run's order."""
    return sorted(episodes, key=lambda episode: -episode_work(episode, mode))


class Executor(Protocol):
    """Runs episodes on its workers (used as a context manager; leaving it on an error ends them at once)."""

    slots: list[int]
    """Episodes in progress per worker."""

    def submit(self, worker: int, episode_id: str) -> None: ...

    def collect(self, timeout_s: float) -> list[tuple[int, EpisodeOutcome | Exception]]:
        """(worker, outcome) of the episodes finished since the last call, waiting up to ``timeout_s`` for
        one; an exception in place of an outcome is a worker's own failure."""
        ...

    def ledger_status(self) -> LedgerStatus: ...

    def stop(self, reason: str) -> None:
        """Refuse every later VLM request (the run is ending)."""
        ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc_info: object) -> None: ...


def run_episodes(
    executor: Executor,
    episode_ids: Sequence[str],
    finished: Callable[[EpisodeOutcome], None],
    tick: Callable[[], None],
    subtask_done: Callable[[SubtaskDone], None] = lambda done: None,
) -> str | None:
    """Hand ``episode_ids`` out in order to the worker with the most free slots, pass every outcome to
    ``finished`` as it comes (and every subtask finished before its episode to ``subtask_done``) and call
    ``tick`` at least every COLLECT_TIMEOUT_S.

    Returns:
        Why the run stopped early (the cost limit: no further episode is started, those in flight end at
        their next request), else None.

    Raises:
        EpisodeFailure: ``--fail-fast`` and an episode failed.
        CacheMissError: a read-only cache had no reply for a call.
        RuntimeError: a worker failed.
    """
    pending = deque(episode_ids)
    in_flight = [0] * len(executor.slots)
    stopped: str | None = None
    while (pending and stopped is None) or any(in_flight):
        while pending and stopped is None:
            free = [capacity - busy for capacity, busy in zip(executor.slots, in_flight, strict=True)]
            worker = max(range(len(free)), key=free.__getitem__)
            if free[worker] <= 0:
                break
            executor.submit(worker, pending.popleft())
            in_flight[worker] += 1
        for worker, outcome in executor.collect(COLLECT_TIMEOUT_S):
            if isinstance(outcome, SubtaskDone):
                subtask_done(outcome)
                continue
            in_flight[worker] -= 1
            if isinstance(outcome, EpisodeFailure | VLMUnrecoverableError | CacheMissError):
                raise outcome
            if isinstance(outcome, Exception):
                raise RuntimeError(f"worker {worker} failed: {outcome}") from outcome
            if isinstance(outcome, EpisodeStopped):
                stopped = stopped or outcome.reason
                continue
            finished(outcome)
        tick()
    return stopped


class LocalExecutor:
    """P workers on this machine, worker i keeping ``slots[i]`` episodes in progress in threads. Worker 0 is
    the driver's own process (ready at once, its imports done: the longest episode starts first); workers
    1..P-1 are processes of ``processes.worker_context`` (forked from a forkserver that has imported their
    modules), which reach the driver's ledger through a LedgerServer and whose log records are re-emitted
    here (``forwarded_worker_logs``)."""

    def __init__(self, setup: RunSetup, slots: list[int], limits: RequestLimits, *, paid_usd: float = 0.0):
        self.slots = list(slots)
        self.ledger = RequestLedger(limits, paid_usd=paid_usd)
        self._setup = setup
        self._worker = EpisodeWorker(setup, ledger=self.ledger)
        self._context = worker_context()
        spawned = len(slots) > 1
        self._outbox = self._context.Queue() if spawned else queue.Queue()
        self._inboxes = [queue.Queue(), *(self._context.Queue() for _ in slots[1:])]
        self._processes: list = []
        self._resources = ExitStack()

    def submit(self, worker: int, episode_id: str) -> None:
        self._inboxes[worker].put(episode_id)

    def collect(self, timeout_s: float) -> list[tuple[int, EpisodeOutcome | Exception]]:
        outcomes = _drain(self._outbox, timeout_s)
        if not outcomes:
            for process in self._processes:
                if process.exitcode is not None:
                    raise RuntimeError(f"{process.name} ended early (exit code {process.exitcode})")
        return outcomes

    def ledger_status(self) -> LedgerStatus:
        return self.ledger.status()

    def stop(self, reason: str) -> None:
        self.ledger.stop(reason)

    def __enter__(self) -> LocalExecutor:
        if len(self.slots) > 1:
            ledger = self._resources.enter_context(LedgerServer(self.ledger)).client()
            log_setup = self._resources.enter_context(forwarded_worker_logs(self._context))
            self._processes = [
                self._context.Process(
                    target=process_main,
                    args=(self._setup, ledger, index, count, self._inboxes[index], self._outbox, log_setup),
                    name=f"episode-worker-{index}",
                    daemon=True,
                )
                for index, count in enumerate(self.slots)
                if index > 0
            ]
        serve_slots(self._worker.run, self._inboxes[0], self._outbox, worker_index=0, slots=self.slots[0])
        for process in self._processes:  # after worker 0's threads: a start waits for the forkserver
            process.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc_info: object) -> None:
        for inbox, count in zip(self._inboxes, self.slots, strict=True):
            for _ in range(count):  # a thread ends after its episode; daemons, they never hold the exit
                inbox.put(None)
        for process in self._processes:
            if exc_type is None:
                process.join(timeout=60)
            if process.is_alive():
                process.terminate()
            process.join(timeout=10)
        self._resources.close()  # the ledger server and the log listener, once the processes are gone


def _drain(outbox: queue.Queue, timeout_s: float) -> list:
    """Whatever ``outbox`` holds, waiting up to ``timeout_s`` for the first item."""
    try:
        items = [outbox.get(timeout=timeout_s)]
    except queue.Empty:
        return []
    while True:
        try:
            items.append(outbox.get_nowait())
        except queue.Empty:
            return items
