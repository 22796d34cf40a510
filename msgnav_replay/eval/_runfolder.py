"""The run folder: what a replay leaves on disk, written atomically so a killed run can resume.

Layout::

    RUN_DIR/
      manifest.json        how the run was made (written by the replay loop; no secrets, ever)
      episodes/ID.json     one EpisodeRecord per finished episode: results, decisions, traces
      images/SHA256.jpg    every image shown to the VLM, stored once by content hash
      contexts/SHA256.json.gz
                           every call's template variables and provider context, stored once by content
                           hash (gzip); a decision names its file by ``context_sha256``
      results.parquet      one row per subtask (RESULTS_SCHEMA), episode order then subtask index
      decisions.jsonl      one DecisionRecord per VLM call, same order, call order within an episode
      summary.json         the metrics (see ``summarize``)
      report.html          the report's index (report/: its episode pages and images)

Every file is written to a temporary name in its folder and moved into place with
``os.replace``, so a reader (or a resumed run) sees a complete file or none. The
last three data files are assembled from ``episodes/`` by :meth:`RunFolder.finalize`;
identical episode files give byte-identical ``results.parquet`` and ``summary.json``
apart from the wall-time figures (``wall_time_s`` column, ``timing`` key).

A call's variables and provider context (what re-renders it: ``prompts bench``, ``eval --epochs``) are
most of its record's size, so they are kept out of ``episodes/`` and ``decisions.jsonl``: the records read
back carry ``context_sha256`` and no variables, and :meth:`RunFolder.with_context` puts them back where a
reader needs them. Runs written before inline them, and read as they are.

Manifest keys read here: ``success_distance`` (m, the dataset's), ``success_rule`` (``stop`` when absent),
``protocol``, ``episode_ids`` (the run's episode order), ``dataset_path`` (for the report's nav maps).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import re
import tempfile
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import pyarrow as pa
import pyarrow.parquet as pq

from ..config import SUCCESS_RULES, SuccessRule
from ..contexts import CONTEXTS_DIR, context_path, read_context
from ..dataset import Dataset, DatasetError
from ._metrics import SR_THRESHOLDS, check_recorded_scores, rescore, summarize
from ._records import (
    DecisionRecord,
    EpisodeRecord,
    RecordError,
    SubtaskResult,
    SubtaskTrace,
    from_json,
    to_json,
)

MANIFEST_JSON = "manifest.json"
EPISODES_DIR = "episodes"
IMAGES_DIR = "images"
RESULTS_PARQUET = "results.parquet"
DECISIONS_JSONL = "decisions.jsonl"
SUMMARY_JSON = "summary.json"
REPORT_HTML = "report.html"

RESULT_COLUMN_TYPES = {"subtask_index": pa.int32()}
"""Columns of ``results.parquet`` whose arrow type is not the one their field's type maps to (format 1)."""


def arrow_type(annotation: Any) -> pa.DataType:
    """The arrow type of a field type: bool, int (int64), float (float64), str, list[T], dict[str, T] (a map);
    ``Annotated`` constraints are looked through. Any other type is refused, so no field is dropped."""
    if typing.get_origin(annotation) is Annotated:
        return arrow_type(typing.get_args(annotation)[0])
    if typing.get_origin(annotation) is list:
        return pa.list_(arrow_type(typing.get_args(annotation)[0]))
    if typing.get_origin(annotation) is dict:
        key, value = typing.get_args(annotation)
        return pa.map_(arrow_type(key), arrow_type(value))
    scalars = {bool: pa.bool_(), int: pa.int64(), float: pa.float64(), str: pa.string()}
    if annotation not in scalars:
        raise TypeError(f"no arrow type for a field of type {annotation!r}")
    return scalars[annotation]


def results_schema(record: type[SubtaskResult] = SubtaskResult) -> pa.Schema:
    """One ``results.parquet`` column per field of the record, in order: ``T | None`` is a nullable
    column of T's type, every other field a non-nullable one (:data:`RESULT_COLUMN_TYPES` overriding)."""
    columns = []
    for name, info in record.model_fields.items():
        options = typing.get_args(info.annotation) if _is_union(info.annotation) else (info.annotation,)
        kinds = [o for o in options if o is not type(None)]
        if len(kinds) != 1:
            raise TypeError(f"results column '{name}': no arrow type for {info.annotation!r}")
        column_type = RESULT_COLUMN_TYPES[name] if name in RESULT_COLUMN_TYPES else arrow_type(kinds[0])
        columns.append(pa.field(name, column_type, nullable=len(kinds) < len(options)))
    return pa.schema(columns)


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


RESULTS_SCHEMA = results_schema()
"""Columns of ``results.parquet``: the fields of :class:`SubtaskResult`, in order."""

NONDETERMINISTIC_RESULT_COLUMNS = ("wall_time_s",)
"""Columns of ``results.parquet`` that differ between identical re-runs."""

NONDETERMINISTIC_DECISION_FIELDS = ("latency_s",)
"""Fields of ``decisions.jsonl`` lines that differ between identical re-runs."""

_SECRET_KEY_WORDS = ("key", "token", "secret", "password")
_SAFE_EPISODE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_ENV_NAME = re.compile(r"[A-Z_][A-Z0-9_]*")
_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read the process umask (it can only be read by setting it)


@dataclass(frozen=True)
class Completeness:
    """How much of a run its records cover."""

    episodes_done: int
    """Episodes recorded (failed ones included: their subtasks are recorded as errors)."""
    episodes_total: int
    """Episodes of the run: the manifest's ``episode_ids`` (the recorded ones without a manifest)."""
    subtasks_done: int
    """Subtasks recorded."""
    subtasks_total: int | None
    """Subtasks of the run; None when episodes are missing and the dataset that holds them is unreadable."""

    @property
    def complete(self) -> bool:
        return self.episodes_done >= self.episodes_total

    def describe(self) -> str:
        """``13 of 64 subtasks (3 of 15 episodes)``."""
        total = "?" if self.subtasks_total is None else self.subtasks_total
        return (
            f"{self.subtasks_done} of {total} subtasks ({self.episodes_done} of {self.episodes_total} "
            "episodes)"
        )


class SecretError(RecordError):
    """A value about to be written to the run folder looks like a secret."""


def find_secrets(value: Any, where: str = "") -> list[str]:
    """Paths of the values that look like secrets, in a JSON-like structure.

    A value looks like a secret when its key contains "key", "token", "secret" or "password"
    (any case) and it is a non-empty string that is not a count (digits only) nor, under a key ending
    in ``_env``, the name of an environment variable; or when any string (key or value) starts with "sk-".
    """
    found: list[str] = []
    if isinstance(value, dict):
        for key, item in value.items():
            path = f"{where}.{key}" if where else str(key)
            if str(key).startswith("sk-"):
                found.append(path)
            secret_name = any(word in str(key).lower() for word in _SECRET_KEY_WORDS)
            names_a_variable = (
                str(key).endswith("_env") and isinstance(item, str) and _ENV_NAME.fullmatch(item)
            )
            if secret_name and isinstance(item, str) and item and not item.isdigit() and not names_a_variable:
                found.append(path)
            else:
                found.extend(find_secrets(item, path))
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            found.extend(find_secrets(item, f"{where}[{index}]"))
    elif isinstance(value, str) and value.startswith("sk-"):
        found.append(where)
    return found


def dumps_json(value: Any, *, indent: int | None = 2) -> str:
    """Canonical JSON: sorted keys, no NaN; indented (files meant for reading) or compact (one line)."""
    separators = None if indent else (",", ":")
    return json.dumps(
        value, sort_keys=True, indent=indent, separators=separators, allow_nan=False, ensure_ascii=False
    )


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one, never a part.

    Writes a temporary file in the same folder, flushes it to disk, then ``os.replace``s it into place.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode() if isinstance(data, str) else data
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(payload)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(temporary, 0o666 & ~_UMASK)  # mkstemp makes 0600; a run folder is for sharing
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def episode_slug(episode_id: str) -> str:
    """An episode id as a name safe in file names and URLs: the id itself when it is plain (letters, digits,
    ``._-``, not starting with a dot or dash), else a slug of it plus a short hash of the id."""
    if _SAFE_EPISODE_NAME.fullmatch(episode_id):
        return episode_id
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", episode_id).strip("._")[:60] or "episode"
    return f"{slug}-{hashlib.sha256(episode_id.encode()).hexdigest()[:12]}"


def episode_filename(episode_id: str) -> str:
    """File name of an episode: ``SLUG.json`` (see :func:`episode_slug`)."""
    return f"{episode_slug(episode_id)}.json"


def result_row(result: SubtaskResult) -> dict[str, Any]:
    """A :class:`SubtaskResult` as a ``results.parquet`` row (template counts as a sorted map)."""
    row = to_json(result)
    row["vlm_calls_by_template"] = sorted(row["vlm_calls_by_template"].items())
    return row


def results_table(results: Sequence[SubtaskResult]) -> pa.Table:
    """The ``results.parquet`` table of the results, in the given order, with :data:`RESULTS_SCHEMA`."""
    return pa.Table.from_pylist([result_row(r) for r in results], schema=RESULTS_SCHEMA)


def read_results_parquet(path: Path) -> list[SubtaskResult]:
    """Read ``results.parquet`` back into :class:`SubtaskResult` records."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as error:
        raise RecordError(path, f"cannot read ({error})") from None
    fields = SubtaskResult.model_fields
    absent = [name for name in RESULTS_SCHEMA.names if name not in table.column_names]
    missing = [name for name in absent if fields[name].is_required()]
    if missing:
        raise RecordError(path, "column missing", field=missing[0])
    defaults = {name: fields[name].get_default(call_default_factory=True) for name in absent}
    present = [name for name in RESULTS_SCHEMA.names if name not in defaults]
    results = []
    for row_number, row in enumerate(table.select(present).to_pylist(), start=1):
        row = {**row, **defaults}  # a column added since the table was written: its field's default
        row["vlm_calls_by_template"] = dict(row["vlm_calls_by_template"] or [])
        results.append(from_json(SubtaskResult, row, file=path, where=f"row {row_number}"))
    return results


def deterministic_table(table: pa.Table) -> pa.Table:
    """The results table without its nondeterministic columns: equal across identical re-runs."""
    return table.drop_columns([c for c in NONDETERMINISTIC_RESULT_COLUMNS if c in table.column_names])


class RunFolder:
    """A run folder (see the module docstring for its layout)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST_JSON

    @property
    def episodes_dir(self) -> Path:
        return self.path / EPISODES_DIR

    @property
    def images_dir(self) -> Path:
        return self.path / IMAGES_DIR

    @property
    def contexts_dir(self) -> Path:
        return self.path / CONTEXTS_DIR

    # -------------------------------------------------------------- manifest

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        """Write ``manifest.json`` atomically; raise :class:`SecretError` if a value looks like a secret."""
        secrets = find_secrets(manifest)
        if secrets:
            raise SecretError(
                self.manifest_path,
                "refusing to write a value that looks like a secret (API keys never go into a run folder)",
                field=secrets[0],
            )
        write_atomic(self.manifest_path, dumps_json(to_json(manifest, "manifest")) + "\n")

    def read_manifest(self) -> dict[str, Any]:
        """The manifest; {} when the run has none (e.g. a folder assembled by hand)."""
        if not self.manifest_path.exists():
            return {}
        raw = self._read_json(self.manifest_path)
        if not isinstance(raw, dict):
            raise RecordError(self.manifest_path, "must hold a JSON object")
        return raw

    def update_manifest(self, changes: dict[str, Any]) -> dict[str, Any]:
        """Merge ``changes`` into the manifest's top level (status, end time...) and rewrite it atomically."""
        manifest = {**self.read_manifest(), **changes}
        self.write_manifest(manifest)
        return manifest

    def success_distance(self) -> float:
        """The run's success distance (m): the manifest's, else its summary.json's."""
        self.require_run()
        source, value = self.manifest_path, self.read_manifest().get("success_distance")
        if value is None and (self.path / SUMMARY_JSON).is_file():
            source, value = self.path / SUMMARY_JSON, self.read_summary().get("success_distance")
        elif value is None and not self.manifest_path.exists():
            raise RecordError(
                self.path, f"neither {MANIFEST_JSON} nor {SUMMARY_JSON} gives the success distance: pass one"
            )
        if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
            raise RecordError(
                source,
                f"expected a positive number, got {value!r} (pass a success distance)",
                field="success_distance",
            )
        return float(value)

    # -------------------------------------------------------------- episodes and images

    def episode_path(self, episode_id: str) -> Path:
        return self.episodes_dir / episode_filename(episode_id)

    def write_episode(self, record: EpisodeRecord) -> Path:
        """Write one finished episode atomically (replacing an earlier file of the same episode), each
        call's variables and provider context in ``contexts/`` (:meth:`store_context`)."""
        path = self.episode_path(record.episode_id)
        document = to_json(record)
        for call in document["decisions"]:
            self.store_context(call)
        write_atomic(path, dumps_json(document, indent=None) + "\n")
        return path

    def store_context(self, call: dict[str, Any]) -> None:
        """Move a call's ``variables`` and ``provider_context`` (a decision record as JSON, changed in
        place) into ``contexts/SHA256.json.gz``, SHA256 that of their canonical JSON, written once (gzip
        level 6, no timestamp: the same context gives the same bytes), and name it ``context_sha256``."""
        if call.get("variables") is None and call.get("provider_context") is None:
            return  # none recorded (a failed step, an older run): nothing to keep
        variables, provider_context = call.pop("variables"), call.pop("provider_context")
        text = dumps_json({"variables": variables, "provider_context": provider_context}, indent=None)
        sha256 = hashlib.sha256(text.encode()).hexdigest()
        path = context_path(self.path, sha256)
        if not path.exists():
            write_atomic(path, gzip.compress(text.encode(), compresslevel=6, mtime=0))
        call["context_sha256"] = sha256

    def with_context(self, call: DecisionRecord) -> DecisionRecord:
        """``call`` with its variables and provider context read back from ``contexts/`` (as it is when
        it names none, or holds them inline as runs recorded before did).

        Raises:
            RecordError: the context file is missing or unreadable.
        """
        if call.context_sha256 is None or call.variables is not None:
            return call
        path = context_path(self.path, call.context_sha256)
        try:
            stored = read_context(path)
        except FileNotFoundError:
            raise RecordError(path, "missing (the context of a recorded call)") from None
        except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as error:
            raise RecordError(path, f"not a gzip-compressed JSON context ({error})") from None
        return call.model_copy(
            update={"variables": stored["variables"], "provider_context": stored["provider_context"]}
        )

    def read_episode_file(self, path: Path) -> EpisodeRecord:
        return from_json(EpisodeRecord, self._read_json(path), file=path)

    def read_episodes(self) -> list[EpisodeRecord]:
        """Every finished episode, in run order: the manifest's ``episode_ids`` first, then the rest by id."""
        records = {}
        for path in self.episode_files():
            record = self.read_episode_file(path)
            if record.episode_id in records:
                raise RecordError(path, f"episode '{record.episode_id}' is stored twice", field="episode_id")
            records[record.episode_id] = record
        order = self.read_manifest().get("episode_ids") or []
        ranked = {episode_id: rank for rank, episode_id in enumerate(order)}
        ids = sorted(records, key=lambda e: (ranked.get(e, len(ranked)), e))
        return [records[e] for e in ids]

    def completed_episodes(self, *, include_failed: bool = True) -> set[str]:
        """Ids of the episodes already written (what ``--resume`` skips); failed ones only if asked."""
        return {r.episode_id for r in self.read_episodes() if include_failed or not r.failed}

    def clean_temp_files(self) -> int:
        """Remove temporary files a killed writer left; returns how many (call with no writer running)."""
        stale = [
            p
            for folder in (self.path, self.episodes_dir, self.images_dir, self.contexts_dir)
            if folder.is_dir()
            for p in folder.glob(".*.tmp")
        ]
        for path in stale:
            path.unlink(missing_ok=True)
        return len(stale)

    def store_image(self, sha256: str, jpeg_bytes: bytes) -> Path:
        """Store an image once under ``images/SHA256.jpg`` (``sha256``: the caller's content hash, 64 hex)."""
        if not _SHA256.fullmatch(sha256):
            raise RecordError(
                self.images_dir, f"expected 64 lowercase hex digits, got '{sha256}'", field="sha256"
            )
        path = self.images_dir / f"{sha256}.jpg"
        if not path.exists():
            write_atomic(path, jpeg_bytes)
        return path

    def image_path(self, sha256: str) -> Path | None:
        """The stored image of a hash, or None if it is not stored."""
        path = self.images_dir / f"{sha256}.jpg"
        return path if _SHA256.fullmatch(sha256) and path.is_file() else None

    # -------------------------------------------------------------- records, whichever files hold them

    def is_run(self) -> bool:
        """The folder holds a run: a manifest, episode files or a results table."""
        return (
            self.manifest_path.is_file()
            or bool(self.episode_files())
            or (self.path / RESULTS_PARQUET).is_file()
        )

    def require_run(self) -> None:
        """Raise :class:`RecordError` unless the folder holds a run."""
        if not self.is_run():
            raise RecordError(
                self.path,
                f"not a run folder (no {MANIFEST_JSON}, {EPISODES_DIR}/ or {RESULTS_PARQUET}): "
                "give the folder an eval run wrote",
            )

    def completeness(self, results: Sequence[SubtaskResult]) -> Completeness:
        """How much of the run ``results`` (its records, see :meth:`results`) cover: the episodes and
        subtasks the manifest's ``episode_ids`` list against those recorded. Subtasks of episodes not
        recorded are counted from the manifest's dataset; when it cannot be read their number is unknown."""
        expected = list(self.read_manifest().get("episode_ids") or [])
        recorded = {r.episode_id for r in results}
        missing = [e for e in expected if e not in recorded]
        subtasks_total: int | None = len(results)
        if missing:
            subtasks_total = self._dataset_subtasks(missing)
            subtasks_total = None if subtasks_total is None else len(results) + subtasks_total
        return Completeness(
            episodes_done=len(recorded),
            episodes_total=len(set(expected) | recorded),
            subtasks_done=len(results),
            subtasks_total=subtasks_total,
        )

    def _dataset_subtasks(self, episode_ids: Sequence[str]) -> int | None:
        """Subtasks of these episodes in the manifest's dataset; None when it cannot be read."""
        dataset_path = self.read_manifest().get("dataset_path")
        try:
            episodes = {e.episode_id: e for e in Dataset(dataset_path).episodes} if dataset_path else {}
        except (DatasetError, OSError, ValueError):
            return None
        if any(e not in episodes for e in episode_ids):
            return None
        return sum(len(episodes[e].subtasks) for e in episode_ids)

    def results(self) -> list[SubtaskResult]:
        """Every subtask result in run order, from ``episodes/`` (else from ``results.parquet``; none for a
        run that has not finished an episode)."""
        self.require_run()
        if self.episode_files():
            return [r for e in self.read_episodes() for r in e.results]
        if (self.path / RESULTS_PARQUET).is_file():
            return read_results_parquet(self.path / RESULTS_PARQUET)
        return []  # a manifest alone: a run that has not finished an episode yet

    def decisions(self) -> list[DecisionRecord]:
        """Every VLM call in run order, from ``episodes/`` (else from ``decisions.jsonl``, else none)."""
        if self.episode_files():
            return [d for e in self.read_episodes() for d in e.decisions]
        path = self.path / DECISIONS_JSONL
        if not path.is_file():
            return []
        records = []
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if line.strip():
                try:
                    raw = json.loads(line)
                except json.JSONDecodeError as error:
                    raise RecordError(path, f"line {number} is not valid JSON ({error})") from None
                records.append(from_json(DecisionRecord, raw, file=path, where=f"line {number}"))
        return records

    def records(self) -> tuple[list[SubtaskResult], list[DecisionRecord], list[SubtaskTrace]]:
        """Results, decisions and traces in run order, reading ``episodes/`` once (traces need it)."""
        self.require_run()
        if not self.episode_files():
            return self.results(), self.decisions(), []
        episodes = self.read_episodes()
        return (
            [r for e in episodes for r in e.results],
            [d for e in episodes for d in e.decisions],
            [t for e in episodes for t in e.traces],
        )

    def read_summary(self) -> dict[str, Any]:
        return self._read_json(self.path / SUMMARY_JSON)

    # -------------------------------------------------------------- assembling

    def success_rule(self) -> SuccessRule:
        """The run's success rule: the manifest's ``success_rule``; ``stop`` for a run made before it was
        recorded (the only rule then)."""
        rule = self.read_manifest().get("success_rule", "stop")
        if rule not in SUCCESS_RULES:
            raise RecordError(
                self.manifest_path, f"unknown success rule {rule!r} ({', '.join(SUCCESS_RULES)})",
                field="success_rule",
            )  # fmt: skip
        return rule

    def protocol(self) -> str | None:
        """The protocol profile the run was made under (the manifest's ``protocol``; None before it was
        recorded)."""
        return self.read_manifest().get("protocol")

    def score(
        self,
        *,
        success_distance: float | None = None,
        thresholds: Sequence[float] = SR_THRESHOLDS,
        success_rule: SuccessRule | None = None,
    ) -> tuple[list[SubtaskResult], list[DecisionRecord], dict[str, Any]]:
        """Rescore the run from its records, writing nothing: (rescored results, decisions, summary).

        Args:
            success_distance: score at this distance (m); default the run's. At the run's own distance and
                rule the recorded S and SPL must match the formulas (else :class:`MetricError`).
            thresholds: the SR sweep.
            success_rule: score under this rule (``stop`` or ``any-stop``); default the run's.
        """
        own_rule = self.success_rule()
        rule = own_rule if success_rule is None else success_rule
        distance = self.success_distance() if success_distance is None else float(success_distance)
        if self.episode_files():
            episodes = self.read_episodes()
            results = [r for e in episodes for r in e.results]
            decisions = [d for e in episodes for d in e.decisions]
            failed = [e.episode_id for e in episodes if e.failed]
        else:
            results, decisions = self.results(), self.decisions()
            failed = list(dict.fromkeys(r.episode_id for r in results if r.error is not None))
        if distance == self.read_manifest().get("success_distance") and rule == own_rule:
            check_recorded_scores(results, distance, rule)
        rescored = [rescore(r, distance, rule) for r in results]
        summary = summarize(
            rescored,
            distance,
            decisions=decisions,
            thresholds=thresholds,
            failed_episodes=failed,
            rule=rule,
            protocol=self.protocol(),
        )
        skipped = self.read_manifest().get("skipped_episodes")
        if skipped:  # not replayed (a broken image, ``eval --skip-broken``): outside every figure
            summary["skipped_episodes"] = skipped
        return rescored, decisions, summary

    def finalize(
        self, *, success_distance: float | None = None, thresholds: Sequence[float] = SR_THRESHOLDS
    ) -> dict[str, Any]:
        """Assemble ``results.parquet``, ``decisions.jsonl`` and ``summary.json`` from the records
        (see :meth:`score` for the arguments) and return the summary written."""
        results, decisions, summary = self.score(success_distance=success_distance, thresholds=thresholds)
        self.write_scores(results, decisions, summary)
        return summary

    def write_scores(
        self, results: Sequence[SubtaskResult], decisions: Sequence[DecisionRecord], summary: dict[str, Any]
    ) -> None:
        """Write what :meth:`score` returned: ``results.parquet``, ``decisions.jsonl``, ``summary.json``."""
        sink = pa.BufferOutputStream()
        pq.write_table(results_table(results), sink, compression="snappy")
        write_atomic(self.path / RESULTS_PARQUET, sink.getvalue().to_pybytes())
        lines = []
        for decision in decisions:
            call = to_json(decision)
            self.store_context(call)
            lines.append(dumps_json(call, indent=None) + "\n")
        write_atomic(self.path / DECISIONS_JSONL, "".join(lines))
        write_atomic(self.path / SUMMARY_JSON, dumps_json(summary) + "\n")

    # -------------------------------------------------------------- helpers

    def episode_files(self) -> list[Path]:
        """The finished episodes' files (``episodes/*.json``, temporary files left out), by name."""
        if not self.episodes_dir.is_dir():
            return []
        return sorted(p for p in self.episodes_dir.glob("*.json") if not p.name.startswith("."))

    @staticmethod
    def _read_json(path: Path) -> Any:
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            raise RecordError(path, "missing") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise RecordError(path, f"not valid JSON ({error})") from None
