"""Reply cassettes: the replies one run used, as text a pull request can diff, read in front of the cache.

A cassette is JSON lines (gzip when the name ends in ``.gz``), one reply a line, each line's keys sorted and
the lines in the order of the calls (episode, subtask, step, template, repair, key), so that re-recording a
run whose replies did not change gives the same bytes and a changed reply changes its line only. A line:
``key`` (the reply cache key), where the call was asked (``episode_id``, ``subtask_index``, ``step``,
``station_id``), ``template``, ``repair`` (0: the first ask, n: the n-th repair re-ask), ``prompt`` (the
rendered text of the call's first message) and ``reply`` (the stored reply less the time it was received,
which would change every line of every re-recording).

A cassette is never written by a run: ``ReplyCache`` looks a key up there first, then on disk. The
recorded prompts let a miss show the recorded prompt nearest to the one that missed
(:meth:`Cassette.nearest`).
"""

from __future__ import annotations

import difflib
import gzip
import io
import json
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

from ._cache import CachedReply

RECEIVED_AT_UNRECORDED = 0.0
"""``CachedReply.created`` of a reply read from a cassette (which does not record it)."""
NEAREST_SHORTLIST = 16
"""Prompts compared exactly when a miss looks for the nearest recorded one."""


class CassetteError(ValueError):
    """A cassette that cannot be read: names the file and the line (exit code 2)."""


@dataclass(frozen=True, kw_only=True)
class CassetteEntry:
    key: str
    episode_id: str
    subtask_index: int
    step: int
    station_id: int | None
    template: str
    repair: int
    """0: the call's first ask; n: its n-th repair re-ask."""
    prompt: str
    """The rendered text of the call's first message."""
    reply: CachedReply

    def sort_key(self) -> tuple:
        return (self.episode_id, self.subtask_index, self.step, self.template, self.repair, self.key)

    def to_line(self) -> str:
        fields = asdict(self)
        del fields["reply"]["created"]
        return json.dumps(fields, sort_keys=True, ensure_ascii=False)

    @classmethod
    def from_line(cls, line: str) -> CassetteEntry:
        fields = json.loads(line)
        reply = CachedReply(**fields.pop("reply"), created=RECEIVED_AT_UNRECORDED)
        return cls(**fields, reply=reply)


def _is_gzip(path: Path) -> bool:
    return path.name.endswith(".gz")


def write_cassette(path: str | os.PathLike, entries: Iterable[CassetteEntry]) -> int:
    """Write ``entries`` to ``path`` (one line each, one per key, in call order; gzip for ``.gz`` with no
    name or time in its header, so the same entries give the same bytes). Returns how many lines."""
    path = Path(path)
    by_key: dict[str, CassetteEntry] = {}
    for entry in sorted(entries, key=CassetteEntry.sort_key):
        by_key.setdefault(entry.key, entry)  # a reply used twice is recorded where it was first asked
    text = "".join(entry.to_line() + "\n" for entry in by_key.values()).encode("utf-8")
    if _is_gzip(path):
        buffer = io.BytesIO()
        with gzip.GzipFile(filename="", mode="wb", fileobj=buffer, mtime=0) as compressed:
            compressed.write(text)
        text = buffer.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text)
    return len(by_key)


@dataclass(frozen=True)
class NearestPrompt:
    entry: CassetteEntry
    diff: str
    """Unified diff from the recorded prompt to the one that missed."""


class Cassette:
    """The replies of a cassette file, by key (read once, never written)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.entries: dict[str, CassetteEntry] = {}
        try:
            raw = self.path.read_bytes()
            text = (gzip.decompress(raw) if _is_gzip(self.path) else raw).decode("utf-8")
        except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as error:
            raise CassetteError(f"cannot read reply cassette {self.path}: {error}") from None
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                entry = CassetteEntry.from_line(line)
            except (TypeError, ValueError, KeyError, AttributeError) as error:
                raise CassetteError(f"{self.path}, line {number}: not a cassette line ({error})") from None
            self.entries[entry.key] = entry

    def get(self, key: str) -> CachedReply | None:
        entry = self.entries.get(key)
        return entry.reply if entry is not None else None

    def nearest(self, template: str, prompt: str) -> NearestPrompt | None:
        """The first-ask prompt of ``template`` most like ``prompt`` (``difflib.SequenceMatcher.ratio``: 2M/T,
        M matching characters of T in both), with the unified diff from it to ``prompt``; None when the
        cassette records no call of ``template``."""
        candidates = [e for e in self.entries.values() if e.template == template and e.repair == 0]
        if not candidates:
            return None
        matcher = difflib.SequenceMatcher(autojunk=False)
        matcher.set_seq2(prompt)

        def likeness(entry: CassetteEntry, exact: bool) -> float:
            matcher.set_seq1(entry.prompt)
            return matcher.ratio() if exact else matcher.quick_ratio()

        # the exact ratio of the closest few by the cheap bound (the first of equals: the file's order)
        shortlist = sorted(candidates, key=lambda e: -likeness(e, exact=False))[:NEAREST_SHORTLIST]
        best = max(shortlist, key=lambda e: likeness(e, exact=True))
        diff = difflib.unified_diff(
            best.prompt.splitlines(),
            prompt.splitlines(),
            fromfile=f"recorded: {best.episode_id} station {best.station_id}",
            tofile="asked now",
            lineterm="",
        )
        return NearestPrompt(best, "\n".join(diff))
