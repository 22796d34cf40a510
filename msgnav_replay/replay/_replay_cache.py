"""The replay cache: per-frame work that does not depend on the VLM's replies, computed once and reused.

What a recorded frame brings to an episode's world is a function of the frame, the perception and graph or
navigation configuration and, for detections, the vocabulary, never of what the agent decided: its lifted
detections (``GraphBuilder.lift_frame``: detection, rooms, back-projection, voxels, DBSCAN), its part of
the explored map (``ExploredMap.contribution``) and the ground-truth instances it shows. Each is kept

- in memory, for the episodes and subtasks of a run in one worker (the arrays are made read-only, so an
  episode cannot change what another reads), and
- on disk (diskcache) in ``replay/`` under the reply cache's folder, for later runs.

Key: sha256 of canonical JSON over the kind of work, :data:`KEY_SCHEMA`, the package version, the dataset's
content hash, the scene and frame, and the configuration the work reads (the perception section for all of
them, with the graph section and the vocabulary for detections, the navigation section for the explored
map). Values on disk are bytes: a JSON header and the arrays' raw bytes (``_pack``); nothing is pickled.

``MSGNavConfig.replay_cache`` false opens none of it (:func:`open_replay_cache` gives None), and results
are identical either way (``tests/test_replay_cache.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import diskcache
import numpy as np

from .. import __version__
from ..graph import LiftedDetection, LiftedFrame
from ..navigation import FrameContribution
from ..vlm import NoPickleDisk

KEY_SCHEMA = "msgnav-replay/replay-frame/1"
"""Part of every key: bump it when a cached kind of work changes its results."""
FOLDER = "replay"
"""The replay cache's folder inside the reply cache's."""
MEMORY_ENTRIES = 8192
"""Entries kept in memory per worker (least recently used dropped first)."""


def frame_work_key(kind: str, **material: Any) -> str:
    """sha256 of canonical JSON (sorted keys, no spaces) of ``kind``, the schema, the package version and
    ``material``."""
    document = {"kind": kind, "schema": KEY_SCHEMA, "version": __version__, **material}
    text = json.dumps(document, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


# ------------------------------------------------------------------------------------------- encoding
def _pack(arrays: dict[str, np.ndarray], meta: Any) -> bytes:
    """One blob: an 8-byte little-endian header length, the JSON header (``meta``, and each array's name,
    dtype, shape and offset into the data) and the arrays' bytes, C order, one after another."""
    header, offset, parts = {"meta": meta, "arrays": []}, 0, []
    for name, array in arrays.items():
        data = np.ascontiguousarray(array).tobytes()
        header["arrays"].append([name, array.dtype.str, list(array.shape), offset])
        parts.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":")).encode()
    return len(text).to_bytes(8, "little") + text + b"".join(parts)


def _unpack(blob: bytes) -> tuple[dict[str, np.ndarray], Any]:
    """:func:`_pack`'s arrays (read-only views of ``blob``) and meta."""
    size = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + size])
    start = 8 + size
    arrays = {}
    for name, dtype, shape, offset in header["arrays"]:
        dtype = np.dtype(dtype)
        count = int(np.prod(shape))
        arrays[name] = np.frombuffer(blob, dtype, count, start + offset).reshape(shape)
    return arrays, header["meta"]


def encode_lifted(lifted: LiftedFrame) -> bytes:
    """A :class:`LiftedFrame` as bytes (points, features; labels, boxes, reasons as JSON)."""
    arrays: dict[str, np.ndarray] = {}
    detections = []
    for index, detection in enumerate(lifted.detections):
        arrays[f"points{index}"] = detection.points
        if detection.feature is not None:
            arrays[f"feature{index}"] = detection.feature
        detections.append(
            {
                "category": detection.category,
                "confidence": detection.confidence,
                "room": detection.room,
                "box": list(detection.box),
            }
        )
    meta = {
        "problem": lifted.problem,
        "detections": detections,
        "bad_input": list(lifted.bad_input),
        "filtered": list(lifted.filtered),
    }
    return _pack(arrays, meta)


def decode_lifted(blob: bytes) -> LiftedFrame:
    arrays, meta = _unpack(blob)
    detections = tuple(
        LiftedDetection(
            points=arrays[f"points{index}"],
            category=entry["category"],
            confidence=float(entry["confidence"]),
            feature=arrays.get(f"feature{index}"),
            room=entry["room"],
            box=tuple(int(v) for v in entry["box"]),
        )
        for index, entry in enumerate(meta["detections"])
    )
    return LiftedFrame(
        problem=meta["problem"],
        detections=detections,
        bad_input=tuple(meta["bad_input"]),
        filtered=tuple(meta["filtered"]),
    )


def encode_contribution(contribution: FrameContribution) -> bytes:
    arrays = {
        "voxel_keys": contribution.voxel_keys,
        "free_cells": contribution.free_cells,
        "occupied_cells": contribution.occupied_cells,
    }
    return _pack(arrays, {"skipped": contribution.skipped})


def decode_contribution(blob: bytes) -> FrameContribution:
    arrays, meta = _unpack(blob)
    return FrameContribution(skipped=meta["skipped"], **arrays)


def encode_instances(instances: frozenset[int] | None) -> bytes:
    """Visible instance ids (None: the frame has no instance image)."""
    ids = np.array(sorted(instances or ()), dtype=np.int64)
    return _pack({"instances": ids}, {"none": instances is None})


def decode_instances(blob: bytes) -> frozenset[int] | None:
    arrays, meta = _unpack(blob)
    return None if meta["none"] else frozenset(int(i) for i in arrays["instances"])


@dataclass(frozen=True)
class Codec:
    """How one kind of work is written to disk and read back."""

    encode: Callable[[Any], bytes]
    decode: Callable[[bytes], Any]


LIFTED = Codec(encode_lifted, decode_lifted)
CONTRIBUTION = Codec(encode_contribution, decode_contribution)
INSTANCES = Codec(encode_instances, decode_instances)


def _read_only(value: Any) -> Any:
    """``value`` with its arrays made read-only (shared between episodes: nothing may change them)."""
    if isinstance(value, LiftedFrame):
        for detection in value.detections:
            _freeze(detection.points, detection.feature)
    elif isinstance(value, FrameContribution):
        _freeze(value.voxel_keys, value.free_cells, value.occupied_cells)
    return value


def _freeze(*arrays: np.ndarray | None) -> None:
    for array in arrays:
        if array is not None:
            array.flags.writeable = False


# ---------------------------------------------------------------------------------------------- cache
class _BytesOnlyDisk(NoPickleDisk):
    """The reply cache's storage rule for the replay cache: ``str`` keys and ``bytes`` values only."""

    cache_name = "replay cache"
    value_type = bytes
    value_name = "bytes"


def open_replay_store(directory: str | os.PathLike) -> diskcache.Cache:
    """The diskcache folder of a replay cache (``str`` keys, ``bytes`` values only)."""
    return diskcache.Cache(str(directory), disk=_BytesOnlyDisk)


@dataclass(frozen=True)
class ReplayCacheStats:
    directory: str
    entries: int
    size_bytes: int


class ReplayCache:
    """Per-frame work by key: memory first, then the disk folder (None: memory only). Thread-safe; a value
    computed twice at once by two threads is the same value, so no work is held under the lock."""

    def __init__(self, directory: str | os.PathLike | None, *, memory_entries: int = MEMORY_ENTRIES):
        self.directory = None if directory is None else Path(directory)
        self._memory: OrderedDict[str, Any] = OrderedDict()
        self._memory_entries = memory_entries
        self._lock = threading.Lock()
        self._store: diskcache.Cache | None = None

    def _disk(self) -> diskcache.Cache | None:
        if self.directory is not None and self._store is None:
            self._store = open_replay_store(self.directory)
        return self._store

    def fetch(self, key: str, codec: Codec, compute: Callable[[], Any]) -> Any:
        """The work under ``key``: from memory, else from disk, else ``compute()`` (then stored in both)."""
        with self._lock:
            if key in self._memory:
                self._memory.move_to_end(key)
                return self._memory[key]
            disk = self._disk()
        blob = disk.get(key) if disk is not None else None
        if blob is not None:
            value = codec.decode(blob)
        else:
            value = compute()
            if disk is not None:
                disk.set(key, codec.encode(value), tag=int(time.time()))  # the tag: when it was stored
        value = _read_only(value)
        with self._lock:
            self._memory[key] = value
            if len(self._memory) > self._memory_entries:
                self._memory.popitem(last=False)
        return value

    def read(self, key: str) -> bytes | None:
        """The bytes stored on disk under ``key`` (None: none, or no disk folder); not kept in memory."""
        disk = self._disk()
        return None if disk is None else disk.get(key)

    def write(self, key: str, blob: bytes) -> None:
        """Store ``blob`` on disk under ``key`` (nothing without a disk folder)."""
        disk = self._disk()
        if disk is not None:
            disk.set(key, blob, tag=int(time.time()))

    def _existing_disk(self) -> diskcache.Cache | None:
        """The disk folder if there is one already (statistics and pruning create none)."""
        return self._disk() if self.directory is not None and self.directory.is_dir() else None

    def stats(self) -> ReplayCacheStats:
        """The disk folder's entries and size (none yet: zero)."""
        disk = self._existing_disk()
        if disk is None:
            return ReplayCacheStats(str(self.directory or ""), entries=0, size_bytes=0)
        return ReplayCacheStats(str(self.directory), entries=len(disk), size_bytes=int(disk.volume()))

    def prune(self, *, older_than_s: float | None = None, now: float | None = None) -> int:
        """Remove the disk entries stored more than ``older_than_s`` seconds before ``now`` (default: the
        current time; None: every entry); returns how many."""
        disk = self._existing_disk()
        if disk is None:
            return 0
        if older_than_s is None:
            return int(disk.clear())
        cutoff = (time.time() if now is None else now) - older_than_s
        removed = 0
        for key in list(disk.iterkeys()):
            value, stored_at = disk.get(key, tag=True)
            if value is not None and (stored_at is None or stored_at < cutoff):
                removed += int(disk.delete(key))
        return removed

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None


def replay_cache_folder(reply_cache_dir: str | os.PathLike) -> Path:
    """Where the replay cache beside the reply cache in ``reply_cache_dir`` lives."""
    return Path(reply_cache_dir) / FOLDER


def open_replay_cache(enabled: bool, reply_cache_dir: str | os.PathLike) -> ReplayCache | None:
    """The replay cache of a run (``MSGNavConfig.replay_cache``): in :func:`replay_cache_folder`; None when
    switched off."""
    return ReplayCache(replay_cache_folder(reply_cache_dir)) if enabled else None
