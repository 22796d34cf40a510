"""The VLM reply cache: every reply stored on disk (diskcache) so that a run repeats bit for bit, for free.

Key: sha256 of canonical JSON over what changes a reply and nothing else: model id, api base, the
output-affecting parameters (temperature, top_p, max_tokens, seed), the messages with every image replaced
by the sha256 of its JPEG bytes, and, for embedded local providers only, the context they read (template,
variables, provider context: the oracle's ground truth changes its answer). Timeouts, retries and
concurrency are not in the key. Values are JSON text; the disk layer refuses to pickle or unpickle.
Errors and refusals are never stored (the client only stores usable replies).

Where: ``--cache-dir``, else $MSGNAV_CACHE_DIR, else the per-user cache folder (platformdirs), so that
runs started from any folder share it.

Policies: ``read-write`` (default), ``read-only`` (a miss raises CacheMissError naming the call),
``refresh`` (ignore hits, store replies), ``off``. A reply cassette (:mod:`._cassette`, ``vlm.cache_file``)
is read in front of the folder and never written.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import diskcache
import platformdirs

from ..config import CACHE_POLICIES, CachePolicy, VLMConfig

if TYPE_CHECKING:
    from ._cassette import Cassette

CACHE_DIR_ENV = "MSGNAV_CACHE_DIR"
CACHE_APP_NAME = "msgnav-replay"
KEY_SCHEMA = "msgnav-replay/vlm-reply/1"
"""Part of every key: bump it when the key's material changes meaning."""


class CacheMissError(LookupError):
    """A ``read-only`` cache has no reply for a call: names the template, the key and the folder, and, once
    the replay adds them, the episode and station; ``nearest_diff`` is the unified diff from the nearest
    prompt a cassette recorded to the one that missed. Its fields are its pickled form (it crosses from a
    worker process to the driver)."""

    def __init__(
        self,
        template: str,
        key: str,
        directory: str | os.PathLike,
        nearest_diff: str | None = None,
        episode_id: str | None = None,
        station_id: int | None = None,
    ) -> None:
        self.template, self.key, self.directory = template, key, Path(directory)
        self.nearest_diff, self.episode_id, self.station_id = nearest_diff, episode_id, station_id
        where = f" at episode {episode_id}, station {station_id}" if episode_id is not None else ""
        super().__init__(
            f"read-only VLM cache {self.directory} has no reply for template '{template}' (key {key})"
            f"{where}; run once with --cache read-write (or --set vlm.cache_policy=read-write) to record it"
        )

    def at(self, episode_id: str, station_id: int | None) -> CacheMissError:
        """The same miss, naming where the replay asked."""
        return CacheMissError(
            self.template, self.key, self.directory, self.nearest_diff, episode_id, station_id
        )

    def __reduce__(self) -> tuple:
        fields = (self.template, self.key, str(self.directory), self.nearest_diff)
        return CacheMissError, (*fields, self.episode_id, self.station_id)


class NoPickleDisk(diskcache.Disk):
    """diskcache storage of ``str`` keys and ``value_type`` values only: nothing is ever pickled or
    unpickled. A cache names itself (``cache_name``) and its values (``value_name``) in the errors."""

    cache_name = "reply cache"
    value_type: type = str
    value_name = "JSON text"

    def put(self, key: Any) -> tuple[Any, bool]:
        if type(key) is not str:
            raise TypeError(f"{self.cache_name} keys must be str, got {type(key).__name__}")
        return super().put(key)

    def get(self, key: Any, raw: bool) -> Any:
        if not raw:
            raise ValueError(f"{self.cache_name} holds a pickled key; refusing to unpickle")
        return super().get(key, raw)

    def store(self, value: Any, read: bool, key: Any = diskcache.core.UNKNOWN) -> tuple[Any, ...]:
        if type(value) is not self.value_type:
            raise TypeError(f"{self.cache_name} values must be {self.value_name}, got {type(value).__name__}")
        return super().store(value, read, key=key)

    def fetch(self, mode: int, filename: str | None, value: Any, read: bool) -> Any:
        if mode == diskcache.core.MODE_PICKLE:
            raise ValueError(f"{self.cache_name} holds a pickled value; refusing to unpickle")
        return super().fetch(mode, filename, value, read)


@dataclass(frozen=True)
class CachedReply:
    """One stored reply: its text and usage, and the call it answered (for stats and prune)."""

    text: str
    finish_reason: str | None
    tokens_in: int
    tokens_out: int
    cost_usd: float | None
    template: str
    model: str
    created: float
    """Unix time the reply was received."""

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CachedReply:
        return cls(**json.loads(text))

    def digest(self) -> str:
        """sha256 of the canonical JSON of every field but ``created``: what a call reads from the reply."""
        fields = {k: v for k, v in asdict(self).items() if k != "created"}
        return hashlib.sha256(canonical_json(fields).encode("ascii")).hexdigest()


def canonical_json(value: Any) -> str:
    """Sorted keys, no whitespace, ASCII: the same value always gives the same text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def reply_cache_key(
    *,
    model: str,
    api_base: str | None,
    parameters: dict[str, Any],
    messages: list[dict[str, Any]],
    local_context: dict[str, Any] | None,
    epoch: int = 0,
) -> str:
    """sha256(canonical JSON of the material above). ``messages`` must already hold image hashes, not data.
    ``epoch`` (a repeat of the run, ``eval --epochs``) is part of the material from 1 on: epoch 0's keys are
    those of a run without repeats."""
    material = {
        "schema": KEY_SCHEMA,
        "model": model,
        "api_base": api_base,
        "parameters": parameters,
        "messages": messages,
        "local_context": local_context,
    } | ({"epoch": epoch} if epoch else {})
    return hashlib.sha256(canonical_json(material).encode("ascii")).hexdigest()


def default_cache_dir() -> Path:
    """The per-user cache folder: ``platformdirs.user_cache_dir`` (``$XDG_CACHE_HOME/msgnav-replay``,
    by default ``~/.cache/msgnav-replay`` on Linux, ``~/Library/Caches/msgnav-replay`` on macOS), the same
    from whichever folder a run starts."""
    return Path(platformdirs.user_cache_dir(CACHE_APP_NAME, appauthor=False))


def resolve_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir`` if given, else $MSGNAV_CACHE_DIR, else :func:`default_cache_dir`."""
    return cache_dir_origin(cache_dir)[0]


def cache_dir_origin(cache_dir: str | os.PathLike | None = None) -> tuple[Path, str]:
    """The cache folder and what chose it: ``--cache-dir``, ``$MSGNAV_CACHE_DIR`` or ``per-user default``."""
    if cache_dir is not None:
        return Path(cache_dir), "--cache-dir"
    from_environment = os.environ.get(CACHE_DIR_ENV)
    if from_environment:
        return Path(from_environment), f"${CACHE_DIR_ENV}"
    return default_cache_dir(), "per-user default"


@dataclass
class CacheStats:
    directory: str
    entries: int
    size_bytes: int
    by_template: dict[str, int] = field(default_factory=dict)
    by_model: dict[str, int] = field(default_factory=dict)
    tokens_in: int = 0
    tokens_out: int = 0
    cost_usd: float = 0.0
    """Sum of the priced replies: what the cached replies cost when first asked."""
    oldest: float | None = None
    newest: float | None = None
    unreadable: int = 0
    """Entries that are not valid reply JSON (left in place; ``clear`` removes them)."""


class ReplyStore(Protocol):
    """Where the reply texts live: the diskcache folder, or a proxy of one (a cluster's workers reach the
    driver's folder through one: the replay's Ray executor)."""

    def get(self, key: str) -> str | None: ...

    def set(self, key: str, value: str) -> object: ...


def open_reply_store(directory: str | os.PathLike) -> diskcache.Cache:
    """The diskcache folder of a reply cache (text keys and values only)."""
    try:
        return diskcache.Cache(str(directory), disk=NoPickleDisk)
    except OSError as error:
        raise OSError(f"cannot open VLM cache {directory}: {error}") from None


class ReplyCache:
    """Replies by key under ``directory``, following ``policy``. Thread-safe (diskcache).

    ``store``: lookups and writes go there instead of the folder itself (which then only names the cache
    in messages); ``stats``, ``clear`` and ``prune`` need the folder. ``cassette``: looked up before the
    folder (which is not opened while the cassette answers), never written."""

    def __init__(
        self,
        directory: str | os.PathLike,
        policy: CachePolicy = "read-write",
        *,
        store: ReplyStore | None = None,
        cassette: Cassette | None = None,
    ) -> None:
        if policy not in CACHE_POLICIES:
            raise ValueError(f"cache policy '{policy}' is not one of {', '.join(CACHE_POLICIES)}")
        self.directory = Path(directory)
        self.policy: CachePolicy = policy
        self._remote = store
        self._store: diskcache.Cache | None = None
        self.cassette = cassette
        self.reask: frozenset[str] = frozenset()
        """Keys looked up as misses (asked again; the new reply is stored over the old one)."""

    def _open(self) -> diskcache.Cache:
        if self._store is None:
            self._store = open_reply_store(self.directory)
        return self._store

    def _replies(self) -> ReplyStore:
        return self._remote if self._remote is not None else self._open()

    def lookup(self, key: str, *, template: str, prompt: str | None = None) -> CachedReply | None:
        """The stored reply, from the cassette, else the folder, or None (a miss; also always under
        ``refresh`` and ``off``).

        Raises:
            CacheMissError: under ``read-only``, when there is no reply for ``key``; with a cassette and
                ``prompt`` (the call's rendered text), it shows the recorded prompt nearest to it.
        """
        if self.policy in ("refresh", "off"):
            return None
        if key not in self.reask:
            if self.cassette is not None and (recorded := self.cassette.get(key)) is not None:
                return recorded
            stored = self._replies().get(key)
            if stored is not None:
                try:
                    return CachedReply.from_json(stored)
                except (TypeError, ValueError):
                    pass
        if self.policy == "read-only":
            raise self._miss(key, template, prompt) from None
        return None

    def peek(self, key: str) -> CachedReply | None:
        """The reply a call of ``key`` would read (cassette, else folder) without raising on a miss; None
        under ``refresh`` and ``off``, for a re-asked key and for a miss."""
        if self.policy in ("refresh", "off") or key in self.reask:
            return None
        if self.cassette is not None and (recorded := self.cassette.get(key)) is not None:
            return recorded
        if self._remote is None and not self.directory.is_dir():
            return None
        stored = self._replies().get(key)
        try:
            return None if stored is None else CachedReply.from_json(stored)
        except (TypeError, ValueError):
            return None

    def holds(self, key: str) -> bool:
        """Whether the cassette or the folder has a reply for ``key`` (whatever the policy; a folder not
        created yet holds none and is not created)."""
        if self.cassette is not None and self.cassette.get(key) is not None:
            return True
        if self._remote is None and not self.directory.is_dir():
            return False
        return self._replies().get(key) is not None

    def _miss(self, key: str, template: str, prompt: str | None) -> CacheMissError:
        nearest = None
        if self.cassette is not None and prompt is not None:
            nearest = self.cassette.nearest(template, prompt)
        return CacheMissError(template, key, self.directory, nearest.diff if nearest is not None else None)

    def store(self, key: str, reply: CachedReply) -> None:
        """Write ``reply`` under ``read-write`` and ``refresh``; nothing under ``read-only`` and ``off``."""
        if self.policy in ("read-write", "refresh"):
            self._replies().set(key, reply.to_json())

    def _entries(self) -> list[tuple[str, str | None]]:
        store = self._open()
        return [(key, store.get(key)) for key in sorted(store.iterkeys())]

    def stats(self) -> CacheStats:
        store = self._open()
        stats = CacheStats(directory=str(self.directory), entries=0, size_bytes=int(store.volume()))
        for _key, stored in self._entries():
            if stored is None:
                continue
            stats.entries += 1
            try:
                reply = CachedReply.from_json(stored)
            except (TypeError, ValueError):
                stats.unreadable += 1
                continue
            stats.by_template[reply.template] = stats.by_template.get(reply.template, 0) + 1
            stats.by_model[reply.model] = stats.by_model.get(reply.model, 0) + 1
            stats.tokens_in += reply.tokens_in
            stats.tokens_out += reply.tokens_out
            stats.cost_usd += reply.cost_usd or 0.0
            stats.oldest = reply.created if stats.oldest is None else min(stats.oldest, reply.created)
            stats.newest = reply.created if stats.newest is None else max(stats.newest, reply.created)
        stats.by_template = dict(sorted(stats.by_template.items()))
        stats.by_model = dict(sorted(stats.by_model.items()))
        return stats

    def clear(self) -> int:
        """Remove every entry; returns how many."""
        return int(self._open().clear())

    def prune(
        self,
        *,
        older_than_s: float | None = None,
        template: str | None = None,
        model: str | None = None,
        keep_keys: set[str] | None = None,
        now: float | None = None,
    ) -> int:
        """Remove entries matching all given filters: received more than ``older_than_s`` seconds before
        ``now`` (default: the current time), of ``template``, of ``model``; never an entry whose key is in
        ``keep_keys`` (alone, it removes every other entry). Unreadable entries always go. Returns how many
        were removed."""
        if older_than_s is None and template is None and model is None and keep_keys is None:
            raise ValueError("prune needs at least one filter (older than, template, model or keep)")
        keep = keep_keys or set()
        cutoff = (time.time() if now is None else now) - older_than_s if older_than_s is not None else None
        store = self._open()
        removed = 0
        for key, stored in self._entries():
            if stored is None or key in keep:
                continue
            try:
                reply = CachedReply.from_json(stored)
            except (TypeError, ValueError):
                removed += int(store.delete(key))
                continue
            if (
                (cutoff is None or reply.created < cutoff)
                and (template is None or reply.template == template)
                and (model is None or reply.model == model)
            ):
                removed += int(store.delete(key))
        return removed

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None

    def __enter__(self) -> ReplyCache:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def open_reply_cache(
    config: VLMConfig, cache_dir: str | os.PathLike | None = None, *, cassette: Cassette | None = None
) -> ReplyCache | None:
    """The cache ``config`` asks for (None under policy ``off``), in ``cache_dir``, else ``config.cache_dir``,
    else $MSGNAV_CACHE_DIR, else the per-user cache folder (:func:`default_cache_dir`), with ``cassette``
    in front of it (default: the one ``config.cache_file`` names, read now)."""
    if config.cache_policy == "off":
        return None
    return ReplyCache(
        resolve_cache_dir(cache_dir if cache_dir is not None else config.cache_dir),
        config.cache_policy,
        cassette=cassette if cassette is not None else open_cassette(config),
    )


def open_cassette(config: VLMConfig) -> Cassette | None:
    """The cassette ``config.cache_file`` names, if any.

    Raises:
        CassetteError: the file cannot be read or holds a line that is not a cassette line.
    """
    from ._cassette import Cassette

    return Cassette(config.cache_file) if config.cache_file else None
