"""The worker side of a run: replaying the episodes handed to one worker, several at once.

A worker is a thread pool in the driver's process, a spawned process, or a Ray actor (:mod:`._executors`,
:mod:`._ray`); it keeps ``slots`` episodes in progress, one thread each (a VLM call is I/O: the threads
wait on the network together, the CPU work between calls takes turns). Everything an episode reads is its
own (graph, explored map, agent, VLM client); the dataset's read-only scene data is opened once per
worker and shared by its episodes. So an episode's record is the same whichever worker, thread or order
replays it.

A worker never raises for an episode: it hands back the record (a failed episode is recorded as such),
:class:`EpisodeStopped` (the run's cost limit was reached: the episode is not written, ``--resume``
replays it, its paid replies in the cache), :class:`EpisodeFailure` (``--fail-fast``), the
``VLMUnrecoverableError`` of a model that stopped answering or the ``CacheMissError`` of a read-only cache
that has no reply for a call.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from ..config import ReplayMode, config_from_dict
from ..dataset import Dataset, Episode
from ..eval import EpisodeRecord, RunFolder, SubtaskResult
from ..processes import keep_freed_memory
from ..vlm import (
    CacheMissError,
    Cassette,
    CostLimitReached,
    LedgerHandle,
    ReplyCache,
    ReplyStore,
    VLMClient,
    VLMError,
    VLMUnrecoverableError,
    open_cassette,
    open_reply_cache,
    resolve_cache_dir,
    stop_after_unrecoverable,
)
from ._agreement import (
    AgreementAnswers,
    ReferenceRun,
    agreed_prefix,
    agreed_record,
    asked_after,
    joined,
    replay_config,
    with_paid_calls,
)
from ._boundaries import BoundaryStore, latest_boundary
from ._episode import Boundary, EpisodeReplay
from ._episode_memo import EpisodeMemo, code_digest, collecting, episode_memo_key, memo_applies
from ._recording import ImageStore
from ._replay_cache import open_replay_cache

logger = logging.getLogger(__name__)
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


class EpisodeFailure(RuntimeError):
    """``--fail-fast``: the first failed episode stopped the run (exit code 1); the message names it and why.
    A plain message, so it crosses back from a worker process or a cluster intact."""


@dataclass(frozen=True)
class EpisodeStopped:
    """An episode abandoned because the run stopped (its cost limit): not written, replayed on resume."""

    episode_id: str
    reason: str


@dataclass(frozen=True)
class SubtaskDone:
    """A subtask finished inside an episode still in progress (for the progress bar; the episode's record
    brings its result)."""

    episode_id: str
    success: bool


EpisodeOutcome = EpisodeRecord | EpisodeStopped | EpisodeFailure | VLMUnrecoverableError | CacheMissError
"""What a worker hands back; the last three stop the run (the driver raises them)."""


@dataclass(frozen=True, kw_only=True)
class RunSetup:
    """What every worker of a run needs, as plain data (it crosses to processes and cluster nodes)."""

    dataset_root: str
    config: dict[str, Any]
    """``MSGNavConfig.to_dict()``, its ``vlm.cache_dir`` resolved to the driver's absolute folder."""
    mode: ReplayMode
    run_dir: str
    fail_fast: bool
    stop_after_errors: int
    """Unrecoverable VLM failures in a row (in one worker) that stop the run."""
    dataset_hash: str
    """The dataset's content hash (the manifest's), part of the replay cache's keys."""
    reask_keys: tuple[str, ...] = ()
    """Reply-cache keys asked again rather than read from the cache (``--retry invalid``)."""
    template_hashes: dict[str, str] = field(default_factory=dict)
    """Each template's sha256 (the manifest's), part of the episode memo's key."""
    packages: dict[str, str | None] = field(default_factory=dict)
    """The installed libraries' versions (the manifest's), part of the episode memo's key."""
    reference_run: str | None = None
    """A run folder an episode is read from where this run's answers agree with that run's, instead of
    replayed (:mod:`._agreement`): ``eval --reference``, or epoch 0's for epoch k >= 1 of ``--epochs``."""
    reference_changed_templates: tuple[str, ...] = ()
    """The templates whose sha256 differs between the reference run and this one."""
    reference_epoch: int = 0
    """The epoch (``vlm.epoch``) the reference run's replies were asked in."""


def freeze_long_lived_objects() -> None:
    """Move every object alive now out of the garbage collector's sight (``gc.freeze``). Called once the
    imports are done (litellm, scipy, pyarrow and their pydantic models: about 430,000 objects), since every
    full collection would walk them again (0.5 s on a 2-core machine, the process's threads paused), and
    once more before a worker process exits (its shutdown would walk them too)."""
    gc.freeze()


@contextmanager
def long_lived_objects_frozen() -> Iterator[None]:
    """:func:`freeze_long_lived_objects` for the block only (``gc.unfreeze`` after it), for a driver that
    may live on, as a notebook running one evaluation after another does: what was alive at the start and
    dies later is still collected."""
    freeze_long_lived_objects()
    try:
        yield
    finally:
        gc.unfreeze()


def failed_episode_record(episode: Episode, message: str) -> EpisodeRecord:
    """An episode that could not run at all: every subtask recorded as an error, nothing lost silently."""
    results = [
        SubtaskResult(
            episode_id=episode.episode_id,
            subtask_index=index,
            goal_type=subtask.goal.type,
            goal_category=subtask.goal.category,
            success=False,
            spl=0.0,
            distance_to_goal=None,
            path_length=0.0,
            shortest_path_length=0.0,
            target_ids=list(subtask.target_ids),
            end_reason="error",
            error=message,
            error_source="replay",
        )
        for index, subtask in enumerate(episode.subtasks)
    ]
    return EpisodeRecord(episode_id=episode.episode_id, scene=episode.scene, results=results, error=message)


class EpisodeWorker:
    """Replays episodes of one run (``run`` may be called from several threads at once).

    Args:
        setup: the run.
        ledger: the run's shared request limits and spending; None: unlimited, unaccounted.
        reply_store: where the reply cache's texts are (a cluster worker's proxy of the driver's
            folder); None: the cache folder itself.
        store_image: where prompt images go; None: the run folder's ``images/``.
    """

    def __init__(
        self,
        setup: RunSetup,
        *,
        ledger: LedgerHandle | None = None,
        reply_store: ReplyStore | None = None,
        store_image: ImageStore | None = None,
    ) -> None:
        self.setup = setup
        self.config = config_from_dict(setup.config)
        stop_after_unrecoverable(setup.stop_after_errors)
        keep_freed_memory()  # frame-sized arrays reused, not faulted in again (a process-wide setting)
        self.ledger = ledger
        self.reply_store = reply_store
        self.store_image = store_image or RunFolder(setup.run_dir).store_image
        self._dataset: Dataset | None = None
        self._dataset_lock = threading.Lock()
        self._cassette: Cassette | None = None
        self._cassette_lock = threading.Lock()
        self.replay_cache = open_replay_cache(
            self.config.replay_cache, resolve_cache_dir(self.config.vlm.cache_dir)
        )
        """Per-frame work shared by this worker's episodes and kept for later runs (None: switched off)."""
        self.reference = (
            ReferenceRun(
                Path(setup.reference_run), frozenset(setup.reference_changed_templates), setup.reference_epoch
            )
            if setup.reference_run is not None
            else None
        )
        """The run an episode is read from where the answers agree (:mod:`._agreement`); None without."""

    def dataset(self) -> Dataset:
        """The dataset, opened on first use and shared by this worker's episodes."""
        with self._dataset_lock:
            if self._dataset is None:
                self._dataset = Dataset(self.setup.dataset_root)
            return self._dataset

    def cassette(self) -> Cassette | None:
        """The run's reply cassette (``vlm.cache_file``), read on first use and shared by this worker's
        episodes."""
        with self._cassette_lock:
            if self._cassette is None:
                self._cassette = open_cassette(self.config.vlm)
            return self._cassette

    def open_cache(self) -> ReplyCache | None:
        vlm = self.config.vlm
        if self.reply_store is None or vlm.cache_policy == "off":
            cache = open_reply_cache(vlm, cassette=self.cassette())
        else:
            cache = ReplyCache(
                vlm.cache_dir or "", vlm.cache_policy, store=self.reply_store, cassette=self.cassette()
            )
        if cache is not None:
            cache.reask = frozenset(self.setup.reask_keys)
        return cache

    def memo(self, episode_id: str, cache: ReplyCache | None) -> EpisodeMemo | None:
        """The episode's memo in the replay cache (``_episode_memo``); None where it does not apply."""
        if not memo_applies(cache, self.replay_cache, self.setup.reask_keys):
            return None
        key = episode_memo_key(
            config=self.setup.config,
            mode=self.setup.mode,
            dataset_hash=self.setup.dataset_hash,
            episode_id=episode_id,
            template_hashes=self.setup.template_hashes,
            code=code_digest(self.config.perception.plugin),
            packages=self.setup.packages,
        )
        return EpisodeMemo(self.replay_cache, key)

    def boundaries(self, episode_id: str) -> BoundaryStore | None:
        """Where the episode's subtask boundaries are kept (:mod:`._boundaries`); None without a replay
        cache."""
        if self.replay_cache is None:
            return None
        material = {
            "config": replay_config(self.setup.config),
            "mode": self.setup.mode,
            "dataset_hash": self.setup.dataset_hash,
            "episode_id": episode_id,
            "code": code_digest(self.config.perception.plugin),
            "packages": self.setup.packages,
        }
        return BoundaryStore(self.replay_cache, material)

    def resumed(
        self,
        replay: EpisodeReplay,
        agreement: tuple[EpisodeRecord, AgreementAnswers] | None,
        boundaries: BoundaryStore | None,
        images: dict[str, bytes],
        on_subtask: Callable[[SubtaskResult], object] | None,
    ) -> tuple[EpisodeReplay, Boundary | None, EpisodeRecord | None]:
        """Where the replay of an episode whose answers agree with the reference's up to a subtask starts:
        the replay kept at the latest such boundary, the boundary and this run's record of the subtasks
        before it (their images stored, their results passed to ``on_subtask``); ``replay`` itself, None
        and None where there is none (:mod:`._boundaries`)."""
        found = None
        if agreement is not None and boundaries is not None:
            found = latest_boundary(boundaries, *agreement, replay)
        if found is None:
            return replay, None, None
        resumed, start = found
        prefix = agreed_prefix(*agreement, start.index)
        self.reference.copy_images(prefix, collecting(self.store_image, images))
        for result in prefix.results:
            if on_subtask is not None:
                on_subtask(result)
        logger.info(
            "episode %s: answers before subtask %d agree with the reference's: replayed from it",
            replay.episode.episode_id,
            start.index,
        )
        return resumed, start, prefix

    def ask_as_reference(
        self, episode_id: str, cache: ReplyCache | None
    ) -> tuple[EpisodeRecord, AgreementAnswers] | None:
        """The reference's record of the episode and this run's answers to its calls, asked in order until
        one disagrees (:mod:`._agreement`); None where that does not apply (no reference or no usable record
        of the episode, a cache that is not read as it is) or a call failed (the replay records the
        failure)."""
        read_as_it_is = cache is not None and cache.policy in ("read-write", "read-only")
        reference = self.reference
        if reference is None or not read_as_it_is or self.setup.reask_keys:
            return None
        record = reference.record(episode_id)
        if record is None:
            return None
        client = VLMClient(self.config.vlm, cache=cache, ledger=self.ledger)
        try:
            asked = reference.ask_again(record, client, self.config.prompts)
        except (VLMError, CacheMissError):
            return None
        return record, asked

    def run(
        self, episode_id: str, on_subtask: Callable[[SubtaskResult], object] | None = None
    ) -> EpisodeOutcome:
        """Replay one episode (see the module docstring for what comes back), each subtask's result passed
        to ``on_subtask`` as it finishes; read back from its memo where nothing it depends on changed."""
        dataset = self.dataset()
        episode = next(e for e in dataset.episodes if e.episode_id == episode_id)
        cache = self.open_cache()
        try:
            memo = self.memo(episode_id, cache)
            if memo is not None and (kept := memo.read_back(cache, self.store_image, on_subtask)) is not None:
                return kept
            images: dict[str, bytes] = {}
            agreement = self.ask_as_reference(episode_id, cache)
            if agreement is not None and agreement[1].agrees:
                record = agreed_record(*agreement)
                self.reference.copy_images(record, collecting(self.store_image, images))
                for result in record.results:
                    if on_subtask is not None:
                        on_subtask(result)
                if memo is not None:
                    memo.keep(record, cache, images)
                logger.info("episode %s: every answer agrees with the reference's: read from it", episode_id)
                return record
            replay = EpisodeReplay(
                dataset,
                episode,
                self.config,
                mode=self.setup.mode,
                cache=cache,
                store_image=collecting(self.store_image, images),
                ledger=self.ledger,
                replay_cache=self.replay_cache,
                dataset_hash=self.setup.dataset_hash,
            )
            boundaries = self.boundaries(episode_id)
            replay, start, prefix = self.resumed(replay, agreement, boundaries, images, on_subtask)
            before = prefix.decisions if prefix is not None else []
            record = replay.run(
                fail_fast=self.setup.fail_fast,
                on_subtask=on_subtask,
                start=start,
                on_boundary=None
                if boundaries is None
                else lambda at, boundary, calls: boundaries.keep(at, boundary, [*before, *calls]),
            )
            if prefix is not None:
                record = joined(prefix, record)
            if agreement is not None:
                record = with_paid_calls(record, asked_after(agreement[1], len(before)))
            if memo is not None:
                memo.keep(record, cache, images)
            return record
        except CostLimitReached as stop:
            return EpisodeStopped(episode_id, str(stop))
        except (VLMUnrecoverableError, CacheMissError) as error:
            return error
        except Exception as error:
            reason = f"{type(error).__name__}: {error}"
            logger.debug("episode %s failed", episode_id, exc_info=True)
            if self.setup.fail_fast:
                return EpisodeFailure(f"--fail-fast: episode {episode_id} failed: {reason}")
            logger.error("episode %s failed: %s", episode_id, reason)
            return failed_episode_record(episode, reason)
        finally:
            if cache is not None:
                cache.close()


def serve_slots(
    run: Callable[..., EpisodeOutcome],
    inbox: Any,
    outbox: Any,
    *,
    worker_index: int,
    slots: int,
) -> list[threading.Thread]:
    """Start ``slots`` daemon threads that take episode ids from ``inbox`` (a queue; None ends one thread)
    and put ``(worker_index, SubtaskDone)`` on ``outbox`` as each subtask finishes, then ``(worker_index,
    outcome)``; an unexpected error is put in place of the outcome. Daemon threads: an interrupted run does
    not wait for its episodes in flight."""

    def serve() -> None:
        while (episode_id := inbox.get()) is not None:

            def done(result: SubtaskResult, episode_id: str = episode_id) -> None:
                outbox.put((worker_index, SubtaskDone(episode_id, result.success)))

            try:
                outbox.put((worker_index, run(episode_id, done)))
            except Exception as error:  # a bug: the driver raises it
                outbox.put(
                    (worker_index, RuntimeError(f"episode {episode_id}: {type(error).__name__}: {error}"))
                )

    threads = [
        threading.Thread(target=serve, name=f"episode-slot-{worker_index}-{slot}", daemon=True)
        for slot in range(slots)
    ]
    for thread in threads:
        thread.start()
    return threads


def end_with_driver() -> None:
    """End this worker process the moment the process that started it ends, however it ended. A driver
    killed with SIGKILL runs no cleanup; its workers would otherwise live on, their episodes failing at the
    ledger they can no longer reach, then waiting for work forever with their memory held."""
    driver = multiprocessing.parent_process()
    if driver is None:
        return

    def watch() -> None:
        wait([driver.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="driver-watch", daemon=True).start()


def process_main(
    setup: RunSetup,
    ledger: LedgerHandle | None,
    worker_index: int,
    slots: int,
    inbox: Any,
    outbox: Any,
    log_setup: tuple[Callable[..., None], tuple],
) -> None:
    """A worker process: ``slots`` episode threads until the driver sends a None per thread.
    ``log_setup`` (an initializer and its arguments) sends its log records to the driver; Ctrl-C is the
    driver's to handle (it ends the worker processes); a driver gone without that (killed) ends it at once
    (:func:`end_with_driver`)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_driver()
    initializer, arguments = log_setup
    initializer(*arguments)
    worker = EpisodeWorker(setup, ledger=ledger)
    freeze_long_lived_objects()
    for thread in serve_slots(worker.run, inbox, outbox, worker_index=worker_index, slots=slots):
        thread.join()
    freeze_long_lived_objects()
