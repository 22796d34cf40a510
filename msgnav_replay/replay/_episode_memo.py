"""The episode memo: a whole episode read back instead of replayed, when nothing it depends on has changed.

An episode's record is a function of the code, the configuration, the templates, the dataset, the episode
and the replies its calls read: the replay is deterministic, so the same inputs and the same replies give the
same calls in the same order, and the same record. After an episode was replayed with every one of its
replies stored in the reply cache, its record is kept in the replay cache (``replay/``, beside the reply
cache) under a key over everything but the replies (:func:`episode_memo_key`), with the reply-cache key and
a digest of each reply it read, and the prompt images it stored. A later run computing the same key looks
each of those replies up again (cassette, then folder, as the run's calls would): when every digest
matches, replaying would make exactly those calls and read exactly those answers, and the kept record is
the episode's, its calls marked as a replay from the cache marks them (:func:`as_read_from_cache`). When
one reply differs or is gone, the episode is replayed.

Not used (the episode is replayed) under ``vlm.cache_policy`` ``off`` or ``refresh``, with ``--retry``'s
re-asked keys, or with ``replay_cache`` false; never kept for an episode with a failed subtask or a call
whose replies are not all in the cache (a refusal, an error). ``cache prune --replay`` removes memos with
the rest of the replay cache.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
import json
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..eval import EpisodeRecord, SubtaskResult
from ..perception import perception_source
from ..vlm import ReplyCache
from ._recording import ImageStore
from ._replay_cache import ReplayCache, frame_work_key

RUN_ONLY_VLM_KEYS = (
    "cache_policy",
    "cache_dir",
    "cache_file",
    "max_concurrency",
    "timeout_s",
    "max_retries",
    "backoff_s",
    "max_retry_after_s",
)
"""``vlm`` keys that change how replies are fetched or where they are kept, never which reply a call reads
or what the episode does with it: left out of the memo key."""


def memo_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` (``MSGNavConfig.to_dict()``) without :data:`RUN_ONLY_VLM_KEYS` and ``replay_cache``."""
    kept = {k: v for k, v in config.items() if k != "replay_cache"}
    kept["vlm"] = {k: v for k, v in config["vlm"].items() if k not in RUN_ONLY_VLM_KEYS}
    return kept


@functools.cache
def source_digest(*roots: str) -> str:
    """sha256 over the ``*.py`` files under each folder in ``roots`` (sorted relative path, then bytes):
    an edit to the code makes every memo a miss."""
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted(Path(root).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def code_digest(perception_plugin: str) -> str:
    """:func:`source_digest` of this package and of the folder of the perception plugin's module."""
    package = Path(__file__).resolve().parents[1]
    source = perception_source(perception_plugin)
    spec = importlib.util.find_spec(source.target.partition(":")[0])
    plugin = Path(spec.origin).resolve().parent if spec is not None and spec.origin else None
    roots = [str(package)] + ([str(plugin)] if plugin is not None and plugin != package else [])
    return source_digest(*roots) + f"|{source.distribution}=={source.version}"


def episode_memo_key(
    *,
    config: dict[str, Any],
    mode: str,
    dataset_hash: str,
    episode_id: str,
    template_hashes: dict[str, str],
    code: str,
    packages: dict[str, str | None],
) -> str:
    """sha256 (``frame_work_key``, kind ``episode``) of everything an episode's record depends on but its
    replies: :func:`memo_config` of the configuration, the replay mode, the dataset's content hash, the
    episode, each template's sha256, :func:`code_digest` and the installed versions of the libraries the
    replay computes with."""
    return frame_work_key(
        "episode",
        config=memo_config(config),
        mode=mode,
        dataset=dataset_hash,
        episode=episode_id,
        templates=template_hashes,
        code=code,
        packages=packages,
    )


def replies_read(record: EpisodeRecord) -> list[str]:
    """The reply-cache keys the episode's calls read, in call order, each once."""
    return list(dict.fromkeys(key for decision in record.decisions for key in decision.cache_keys))


def as_read_from_cache(record: EpisodeRecord, wall_time_s: float) -> EpisodeRecord:
    """``record`` as a replay answered wholly by the reply cache records it: every call a cache hit with no
    request (``cache_hit`` true, ``requests`` 0, ``latency_s`` 0), every subtask ``vlm_requests`` 0 and
    ``cache_hits`` = its ``vlm_calls``, and ``wall_time_s`` this read's time shared equally among the
    subtasks."""
    share = wall_time_s / max(len(record.results), 1)
    decisions = [
        d.model_copy(update={"cache_hit": True, "requests": 0, "latency_s": 0.0}) for d in record.decisions
    ]
    results = [
        r.model_copy(update={"vlm_requests": 0, "cache_hits": r.vlm_calls, "wall_time_s": share})
        for r in record.results
    ]
    return record.model_copy(update={"decisions": decisions, "results": results})


def _image_key(sha256: str) -> str:
    return frame_work_key("prompt-image", sha256=sha256)


@dataclasses.dataclass
class EpisodeMemo:
    """An episode's memo in a run's replay cache: ``read_back`` before replaying it, ``keep`` after."""

    store: ReplayCache
    key: str

    def read_back(
        self,
        replies: ReplyCache,
        store_image: ImageStore,
        on_subtask: Callable[[SubtaskResult], object] | None,
    ) -> EpisodeRecord | None:
        """The kept record (its images stored with ``store_image``, each result passed to ``on_subtask``)
        when every reply it read is still the same; None (replay it) otherwise."""
        started = time.perf_counter()
        blob = self.store.read(self.key)
        if blob is None:
            return None
        kept = json.loads(zlib.decompress(blob))
        for key, digest in kept["replies"]:
            reply = replies.peek(key)
            if reply is None or reply.digest() != digest:
                return None
        images = [(sha256, self.store.read(_image_key(sha256))) for sha256 in kept["images"]]
        if any(jpeg is None for _, jpeg in images):
            return None
        record = EpisodeRecord.model_validate_json(kept["record"], strict=True)
        record = as_read_from_cache(record, time.perf_counter() - started)
        for sha256, jpeg in images:
            store_image(sha256, jpeg)
        for result in record.results:
            if on_subtask is not None:
                on_subtask(result)
        return record

    def keep(self, record: EpisodeRecord, replies: ReplyCache, images: dict[str, bytes]) -> bool:
        """Keep ``record`` (read from the cache: :func:`as_read_from_cache`, its time set again when read
        back) with its replies' digests and ``images`` (sha256 -> JPEG); False (nothing kept) when a
        subtask failed or a reply it read is not in the cache."""
        if record.failed:
            return False
        digests = []
        for key in replies_read(record):
            reply = replies.peek(key)
            if reply is None:
                return False
            digests.append([key, reply.digest()])
        for sha256, jpeg in images.items():
            self.store.write(_image_key(sha256), jpeg)
        document = {
            "record": as_read_from_cache(record, 0.0).model_dump_json(),
            "replies": digests,
            "images": sorted(images),
        }
        self.store.write(self.key, zlib.compress(json.dumps(document).encode(), 1))
        return True


def collecting(store_image: ImageStore, into: dict[str, bytes]) -> ImageStore:
    """``store_image`` that also puts each image in ``into`` (what the episode's memo keeps)."""

    def store(sha256: str, jpeg: bytes) -> object:
        into[sha256] = jpeg
        return store_image(sha256, jpeg)

    return store


def memo_applies(replies: ReplyCache | None, store: ReplayCache | None, reask: Sequence[str]) -> bool:
    """Whether a run's episodes may be read back: a replay cache, a reply cache read as it is (``read-write``
    or ``read-only``) and no key asked again."""
    return (
        store is not None
        and replies is not None
        and replies.policy in ("read-write", "read-only")
        and not reask
    )
