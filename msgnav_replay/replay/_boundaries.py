"""Subtask boundaries: an episode's replay kept between two of its subtasks, so that a run whose answers
agree with an earlier run's up to a subtask starts that subtask from the earlier run's state instead of
replaying the episode from its start.

The replay is deterministic: the state it reaches at the end of subtask k - 1 (the scene graph, the explored
map, the vocabulary, the agent, where the agent stands) is a function of the code, the dataset, the replay
configuration (``replay_config``: without the templates folder and the epoch), the mode, the episode and the
decisions of the calls before it. After each subtask but the last (one that failed aside), the replay is
pickled into the replay cache under a key over all of those (:func:`boundary_key`, the decisions as JSON).
A run with a reference (``eval --reference``, epoch k >= 1 of ``--epochs``) whose answers agree with the
reference's through the calls of subtasks 0 .. k - 1 and not after reads the state after subtask k - 1
back and replays from subtask k on (``EpisodeWorker.run``).

What the replay holds of its run is not pickled but named, and each name resolved to the resuming run's
own object (pickle's persistent ids): the dataset, the episode, the scene and its parts, the configuration
and its sections, the VLM client, the image store, the perception plugin, the room recogniser (a cache of
its text embeddings) and the replay cache. The agent's
cache of loaded frames comes back empty (a frame read again is the same frame). So the resumed replay
asks with the resuming run's templates, client and cache.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import pickle
import zlib
from collections.abc import Sequence
from typing import Any

from ..eval import DecisionRecord, EpisodeRecord
from ._agreement import AgreementAnswers, agreed_subtasks
from ._episode import Boundary, EpisodeReplay
from ._replay_cache import ReplayCache, frame_work_key

logger = logging.getLogger(__name__)

IMMUTABLE = (int, float, complex, str, bytes, bool, tuple, frozenset, type(None))
"""Values never named (a copy is the same value; small ints and strings are shared by identity)."""


def boundary_key(
    *,
    config: dict[str, Any],
    mode: str,
    dataset_hash: str,
    episode_id: str,
    code: str,
    packages: dict[str, str | None],
    decisions: Sequence[DecisionRecord],
) -> str:
    """sha256 (``frame_work_key``, kind ``subtask-boundary``) of what the replay's state after
    ``decisions`` depends on: ``config`` (``replay_config`` of the configuration), the mode, the dataset's
    content hash, the episode, ``code_digest``, the libraries' versions, and each call before the boundary
    as [template, decision] in call order (where the boundary is follows from them)."""
    return frame_work_key(
        "subtask-boundary",
        config=config,
        mode=mode,
        dataset=dataset_hash,
        episode=episode_id,
        code=code,
        packages=packages,
        decisions=[[d.template, d.decision] for d in decisions],
    )


def run_objects(replay: EpisodeReplay) -> dict[str, Any]:
    """The objects of a replay that belong to its run, by name (what a snapshot names instead of holding)."""
    named: dict[str, Any] = {
        "dataset": replay.dataset,
        "episode": replay.episode,
        "scene": replay.scene,
        "client": replay.client,
        "store_image": replay.store_image,
        "perception": replay.world.perception,
        "replay_cache": replay.world.replay_cache,
        "room_recogniser": replay.world.builder.room_recogniser,
        "agent_frames": replay.agent._frames,
    }
    for prefix, config in (("config", replay.config), ("world_config", replay.world.config)):
        named[prefix] = config
        named.update({f"{prefix}.{f.name}": getattr(config, f.name) for f in dataclasses.fields(config)})
    named.update({f"scene.{name}": value for name, value in vars(replay.scene).items()})
    return {name: value for name, value in named.items() if not isinstance(value, IMMUTABLE)}


class _NamingPickler(pickle.Pickler):
    """Pickles a replay, each of its run's objects as its name."""

    def __init__(self, file: io.BytesIO, names: dict[int, str]):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.names = names

    def persistent_id(self, obj: Any) -> str | None:
        return self.names.get(id(obj))


class _NamedUnpickler(pickle.Unpickler):
    """Unpickles a replay, each name resolved to the resuming run's object."""

    def __init__(self, file: io.BytesIO, objects: dict[str, Any]):
        super().__init__(file)
        self.objects = objects

    def persistent_load(self, name: str) -> Any:
        if name in self.objects:
            return self.objects[name]
        if name.startswith("scene."):  # a part the scene computes when first asked (a cached property)
            return getattr(self.objects["scene"], name.removeprefix("scene."))
        raise pickle.UnpicklingError(f"a subtask boundary names {name!r}, which this run has no object for")


def snapshot(replay: EpisodeReplay, boundary: Boundary) -> bytes:
    """The replay and the boundary, pickled with its run's objects named (:func:`run_objects`), compressed
    (zlib level 1)."""
    names = {id(value): name for name, value in run_objects(replay).items()}
    buffer = io.BytesIO()
    _NamingPickler(buffer, names).dump((replay, boundary))
    return zlib.compress(buffer.getvalue(), 1)


def restore(blob: bytes, fresh: EpisodeReplay) -> tuple[EpisodeReplay, Boundary]:
    """The replay and boundary of a :func:`snapshot`, its run's objects those of ``fresh`` (a replay of the
    same episode made by the resuming run)."""
    buffer = io.BytesIO(zlib.decompress(blob))
    replay, boundary = _NamedUnpickler(buffer, run_objects(fresh)).load()
    return replay, boundary


class BoundaryStore:
    """Where an episode's boundaries are kept and found: the replay cache, under :func:`boundary_key` with
    the run's key material (``material``: every argument of it but the decisions)."""

    def __init__(self, cache: ReplayCache, material: dict[str, Any]):
        self.cache = cache
        self.material = material

    def keep(self, replay: EpisodeReplay, boundary: Boundary, decisions: Sequence[DecisionRecord]) -> None:
        """Store the replay at ``boundary``, reached after ``decisions``; a replay that cannot be pickled
        (a plugin holding something pickle cannot copy) is logged and left out."""
        try:
            blob = snapshot(replay, boundary)
        except (pickle.PicklingError, TypeError, AttributeError) as error:
            logger.debug("subtask boundary %d not kept: %s", boundary.index, error)
            return
        self.cache.write(boundary_key(**self.material, decisions=decisions), blob)

    def find(
        self, decisions: Sequence[DecisionRecord], fresh: EpisodeReplay
    ) -> tuple[EpisodeReplay, Boundary] | None:
        """The replay kept after ``decisions`` and its boundary, its run's objects those of ``fresh``; None
        when none is kept, or one that cannot be read back (said in a warning: the episode is replayed from
        its start)."""
        blob = self.cache.read(boundary_key(**self.material, decisions=decisions))
        if blob is None:
            return None
        try:
            return restore(blob, fresh)
        except (
            pickle.UnpicklingError,
            zlib.error,
            EOFError,
            AttributeError,
            ImportError,
            TypeError,
        ) as error:
            logger.warning(
                "a kept subtask boundary of episode %s cannot be read: %s", fresh.episode.episode_id, error
            )
            return None


def latest_boundary(
    store: BoundaryStore, reference: EpisodeRecord, asked: AgreementAnswers, fresh: EpisodeReplay
) -> tuple[EpisodeReplay, Boundary] | None:
    """The replay kept at the latest boundary up to which every answer of this run agreed with the
    reference's (:func:`agreed_subtasks`), after the reference's calls before it; None when no such boundary
    is kept (the reference was made without a replay cache, or its subtask there failed)."""
    for index in range(agreed_subtasks(reference, asked), 0, -1):
        found = store.find([d for d in reference.decisions if d.subtask_index < index], fresh)
        if found is not None:
            return found
    return None
