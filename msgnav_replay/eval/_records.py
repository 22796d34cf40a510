"""Typed records a replay run produces (DESIGN.md section 6, issue "eval").

One :class:`SubtaskResult` per subtask (a row of ``results.parquet``), one
:class:`DecisionRecord` per VLM call (a line of ``decisions.jsonl``) and one
:class:`SubtaskTrace` per subtask (what ``report.html`` draws). An
:class:`EpisodeRecord` bundles the three for one episode: it is the unit the
run folder writes atomically as each episode finishes.

Records validate at construction and convert to and from plain JSON with
:func:`to_json` / :func:`from_json`; numpy scalars and arrays are accepted on
the way in and become JSON numbers and lists. Positions are ``[x, y, z]`` in
metres, world frame, y-up; the top-down plane is (x, z) as in the nav map.
"""

from __future__ import annotations

import base64
import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

GOAL_TYPES = ("object", "description", "image")
"""The goal types of GOAT-Bench, in the order summaries and reports list them."""

EXPLORED_UNKNOWN, EXPLORED_FREE, EXPLORED_OBSTACLE = 0, 1, 2
"""Cell codes of an :class:`ExploredSnapshot` grid."""


class RecordError(ValueError):
    """A run record that cannot be read or written, located by file and field."""

    def __init__(self, file: str | Path | None, message: str, *, field: str | None = None):
        self.file = None if file is None else str(file)
        self.field = field
        self.message = message
        super().__init__(self.describe())

    def describe(self) -> str:
        """``file[ field F]: message`` — one line, no traceback."""
        where = self.file or "<record>"
        if self.field:
            where += f" field '{self.field}'"
        return f"{where}: {self.message}"


def _check(condition: bool, name: str, message: str) -> None:
    if not condition:
        raise RecordError(None, message, field=name)


@dataclass(frozen=True, kw_only=True)
class SubtaskResult:
    """The outcome of one subtask: a row of ``results.parquet``."""

    episode_id: str
    """Episode the subtask belongs to."""
    subtask_index: int
    """Position of the subtask in its episode (0-based)."""
    goal_type: str
    """``object``, ``description`` or ``image``."""
    goal_category: str
    """Ground-truth category of the goal (kept for analysis, never shown to the agent)."""
    success: bool
    """The agent stopped (``stopped``) with distance_to_goal < success_distance of the run."""
    spl: float
    """Success weighted by path length, S * L* / max(L*, L), in [0, 1]."""
    distance_to_goal: float | None
    """Geodesic distance (m) on the nav map from the final position to the nearest goal viewpoint;
    None when it could not be measured (an error before the agent had a position), counted as a failure."""
    stopped: bool = False
    """The agent ended the subtask itself, at a target it chose (Habitat's STOP action). A subtask that ran
    out of route or steps fails wherever it ended, as in Habitat, where success requires calling STOP."""
    path_length: float
    """L: length (m) of the path the agent took (stations visited, then the final leg)."""
    shortest_path_length: float
    """L*: geodesic distance (m) from the subtask's start to the nearest goal viewpoint."""
    chosen_object_id: int | None = None
    """Graph object the agent settled on as the target; None if it chose none."""
    chosen_category: str | None = None
    """Category of the chosen graph object."""
    target_ids: list[int] = field(default_factory=list)
    """Ground-truth instance ids that satisfy the goal."""
    target_seen: bool = False
    """A graph object matched to a target instance existed at some step."""
    target_chosen: bool = False
    """The chosen graph object matched a target instance."""
    steps: int = 0
    """Decision steps taken in the subtask."""
    vlm_calls_by_template: dict[str, int] = field(default_factory=dict)
    """VLM calls per prompt template name (cache hits included)."""
    vlm_calls: int = 0
    """VLM calls made by the agent (cache hits included)."""
    vlm_requests: int = 0
    """Calls that reached the provider (not answered by the cache), retries included."""
    tokens_in: int = 0
    """Prompt tokens over the subtask's calls."""
    tokens_out: int = 0
    """Completion tokens over the subtask's calls."""
    images_sent: int = 0
    """Images attached to the subtask's prompts."""
    cache_hits: int = 0
    """Calls answered by the reply cache."""
    invalid_answers: int = 0
    """Replies that could not be parsed into a valid decision."""
    repairs: int = 0
    """Re-asks after an invalid answer."""
    fallbacks: int = 0
    """Decisions taken by a fallback rule because no valid answer came."""
    cost_usd: float = 0.0
    """Provider cost of the subtask's requests (USD; 0 for cache hits and local providers)."""
    frontier_regret_m: float | None = None
    """Mean over the subtask's frontier choices of (geodesic distance to the goal after the chosen frontier
    minus the smallest such distance over the frontiers offered), m; None if no frontier was chosen."""
    frontier_choices: int = 0
    """Number of frontier choices averaged in frontier_regret_m."""
    revisits: int = 0
    """Moves onto a station already on the subtask's path (explore mode: back-tracking)."""
    unreachable_frontiers: int = 0
    """Frontier choices the nav graph could not reach (e.g. behind a cut); exploration went on elsewhere."""
    end_reason: str = "route-exhausted"
    """Why the subtask ended: ``verified-target``, ``route-exhausted``, ``step-budget``, ``error``, ..."""
    error: str | None = None
    """What went wrong when the subtask failed by an error; None otherwise."""
    wall_time_s: float = 0.0
    """Wall-clock time of the subtask (s). Nondeterministic: excluded from reproducibility checks."""

    def __post_init__(self) -> None:
        _check(bool(self.episode_id), "episode_id", "must be a non-empty string")
        _check(self.subtask_index >= 0, "subtask_index", f"must be >= 0, got {self.subtask_index}")
        _check(bool(self.goal_type), "goal_type", "must be a non-empty string")
        _check(0.0 <= self.spl <= 1.0, "spl", f"must lie in [0, 1], got {self.spl}")
        _check(not (self.spl > 0 and not self.success), "spl", "must be 0 when the subtask failed")
        if self.distance_to_goal is not None:
            _check(
                self.distance_to_goal >= 0, "distance_to_goal", f"must be >= 0, got {self.distance_to_goal}"
            )
        _check(self.path_length >= 0, "path_length", f"must be >= 0, got {self.path_length}")
        _check(
            self.shortest_path_length >= 0,
            "shortest_path_length",
            f"must be >= 0, got {self.shortest_path_length}",
        )
        for name in (
            "steps",
            "vlm_calls",
            "vlm_requests",
            "tokens_in",
            "tokens_out",
            "images_sent",
            "cache_hits",
            "invalid_answers",
            "repairs",
            "fallbacks",
            "frontier_choices",
        ):
            _check(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        _check(self.cost_usd >= 0, "cost_usd", f"must be >= 0, got {self.cost_usd}")
        _check(
            (self.frontier_regret_m is None) == (self.frontier_choices == 0),
            "frontier_regret_m",
            "must be None exactly when frontier_choices is 0",
        )
        _check(bool(self.end_reason), "end_reason", "must be a non-empty string")

    @property
    def key(self) -> tuple[str, int]:
        """(episode_id, subtask_index): identifies the subtask within a run."""
        return self.episode_id, self.subtask_index


@dataclass(frozen=True, kw_only=True)
class DecisionRecord:
    """One VLM call: a line of ``decisions.jsonl``."""

    episode_id: str
    """Episode of the call."""
    subtask_index: int
    """Subtask of the call (0-based)."""
    step: int
    """Decision step within the subtask (0-based)."""
    station_id: int | None
    """Station the agent stood at; None when not at a station."""
    template: str
    """Prompt template name (``kss_select``, ``find_target``, ``explore_frontier``, ``verify``, ...)."""
    text: str
    """The rendered prompt text."""
    image_hashes: list[str] = field(default_factory=list)
    """SHA-256 hashes of the images attached, in prompt order (files under ``images/``)."""
    raw_reply: str | None = None
    """The VLM's reply verbatim; None when no reply came."""
    decision: Any = None
    """The parsed decision (any JSON value); None when the reply was invalid."""
    valid: bool = False
    """The reply parsed into a valid decision."""
    cache_hit: bool = False
    """Answered by the reply cache, no request made."""
    requests: int = 0
    """Requests sent to the provider for this call (0 on a cache hit, more than 1 with retries)."""
    tokens_in: int = 0
    """Prompt tokens."""
    tokens_out: int = 0
    """Completion tokens."""
    latency_s: float = 0.0
    """Wall-clock latency of the call (s). Nondeterministic."""
    cost_usd: float = 0.0
    """Provider cost of the call (USD)."""
    cache_keys: list[str] = field(default_factory=list)
    """Reply-cache keys of the call's replies (the answer, then any repairs): what ``cache prune
    --keep-run`` keeps."""

    def __post_init__(self) -> None:
        _check(bool(self.episode_id), "episode_id", "must be a non-empty string")
        _check(bool(self.template), "template", "must be a non-empty string")
        for name in ("subtask_index", "step", "requests", "tokens_in", "tokens_out"):
            _check(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True)
class ExploredSnapshot:
    """The explored area after a decision step, as a small uint8 grid stored as a base64 PNG.

    Cells use the nav map's convention: cell [row, col] covers x in origin[0] + col*res .. +res and
    z in origin[1] + row*res .. +res. Codes: 0 unknown, 1 explored free, 2 obstacle.
    """

    step: int
    """Decision step after which the snapshot was taken."""
    origin: list[float]
    """(x, z) of cell [0, 0]'s corner (m)."""
    resolution: float
    """Metres per cell of the stored grid."""
    png_base64: str
    """The uint8 grid, PNG-encoded, base64 (ASCII)."""

    @classmethod
    def from_grid(
        cls,
        *,
        step: int,
        grid: np.ndarray,
        origin: np.ndarray | list[float],
        resolution: float,
        max_side: int = 160,
    ) -> ExploredSnapshot:
        """Encode a grid of codes (0/1/2), downsampled by block maximum so neither side exceeds ``max_side``.

        Block maximum keeps obstacles over free over unknown: factor f = ceil(max(H, W) / max_side),
        stored cell [i, j] = max(grid[i*f:(i+1)*f, j*f:(j+1)*f]), stored resolution = f * resolution.
        """
        codes = np.asarray(grid, dtype=np.uint8)
        if codes.ndim != 2 or codes.size == 0:
            raise RecordError(None, f"expected a non-empty 2-D grid, got shape {codes.shape}", field="grid")
        factor = max(1, math.ceil(max(codes.shape) / max_side))
        rows, cols = -(-codes.shape[0] // factor) * factor, -(-codes.shape[1] // factor) * factor
        padded = np.zeros((rows, cols), dtype=np.uint8)
        padded[: codes.shape[0], : codes.shape[1]] = codes
        pooled = padded.reshape(rows // factor, factor, cols // factor, factor).max(axis=(1, 3))
        ok, encoded = cv2.imencode(".png", pooled)
        if not ok:
            raise RecordError(None, "PNG encoding failed", field="grid")
        return cls(
            step=int(step),
            origin=[float(v) for v in np.asarray(origin, dtype=np.float64)[:2]],
            resolution=float(resolution) * factor,
            png_base64=base64.b64encode(encoded.tobytes()).decode(),
        )

    def grid(self) -> np.ndarray:
        """The stored uint8 grid [H, W]."""
        buffer = np.frombuffer(base64.b64decode(self.png_base64), dtype=np.uint8)
        decoded = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
        if decoded is None or decoded.ndim != 2:
            raise RecordError(None, "not a single-channel PNG", field="png_base64")
        return decoded


@dataclass(frozen=True, kw_only=True)
class TraceObject:
    """A graph object at the end of the subtask."""

    object_id: int
    """Graph object id."""
    category: str
    """Its category (majority vote)."""
    position: list[float]
    """Its centre [x, y, z] (m)."""
    matched_instance_id: int | None = None
    """Ground-truth instance it was matched to, if any."""


@dataclass(frozen=True, kw_only=True)
class TraceStep:
    """What the agent was offered, shown and answered at one decision step."""

    step: int
    """Decision step (0-based)."""
    station_id: int | None
    """Station the agent stood at."""
    position: list[float]
    """Agent position [x, y, z] (m)."""
    frontiers: list[list[float]] = field(default_factory=list)
    """Positions [x, y, z] of the frontiers offered to the VLM."""
    chosen_frontier: int | None = None
    """Index into ``frontiers`` of the one chosen; None if none was chosen."""
    image_hashes: list[str] = field(default_factory=list)
    """Key images shown to the VLM at this step (SHA-256, files under ``images/``)."""
    answers: list[str] = field(default_factory=list)
    """The VLM's answers at this step, in call order."""

    def __post_init__(self) -> None:
        if self.chosen_frontier is not None:
            _check(
                0 <= self.chosen_frontier < len(self.frontiers),
                "chosen_frontier",
                f"index {self.chosen_frontier} outside the {len(self.frontiers)} frontiers offered",
            )


@dataclass(frozen=True, kw_only=True)
class VVDTrace:
    """The visibility-based viewpoint decision (paper Algorithm 2) that ended the subtask."""

    candidates: list[list[float]]
    """Candidate viewpoints [x, y, z] (m)."""
    scores: list[float]
    """Visibility score of each candidate, in [0, 1]."""
    chosen: int | None
    """Index of the chosen candidate; None when VVD fell back."""
    target_position: list[float] | None = None
    """Centre [x, y, z] of the target the viewpoints look at."""
    fallback: str | None = None
    """Why VVD fell back to the nearest traversable point, if it did."""
    snapped: int = 0
    """The last ``snapped`` candidates are untraversable ones moved to their nearest navigable points
    (``vvd.snap_candidates``)."""

    def __post_init__(self) -> None:
        _check(
            len(self.scores) == len(self.candidates),
            "scores",
            f"{len(self.scores)} scores for {len(self.candidates)} candidates",
        )
        if self.chosen is not None:
            _check(
                0 <= self.chosen < len(self.candidates),
                "chosen",
                f"index {self.chosen} outside the {len(self.candidates)} candidates",
            )


@dataclass(frozen=True, kw_only=True)
class SubtaskTrace:
    """What the report draws for one subtask (stored in the episode's file)."""

    episode_id: str
    """Episode of the subtask."""
    subtask_index: int
    """Subtask index (0-based)."""
    scene: str
    """Scene id (its nav map is drawn underneath)."""
    start_position: list[float]
    """Where the subtask started [x, y, z] (m)."""
    final_position: list[float]
    """Where it ended [x, y, z] (m)."""
    path: list[list[float]] = field(default_factory=list)
    """Positions [x, y, z] in order: stations visited, then the final leg."""
    explored: list[ExploredSnapshot] = field(default_factory=list)
    """Explored-area snapshots in step order (a few are enough to show it growing)."""
    objects: list[TraceObject] = field(default_factory=list)
    """Graph objects at the end of the subtask."""
    steps: list[TraceStep] = field(default_factory=list)
    """Per decision step: frontiers offered and chosen, key images, answers."""
    chosen_object_id: int | None = None
    """Graph object chosen as the target; None if none."""
    viewpoints: list[list[float]] = field(default_factory=list)
    """Ground-truth goal viewpoints [x, y, z] (m)."""
    target_ids: list[int] = field(default_factory=list)
    """Ground-truth instances that satisfy the goal (objects matched to them are drawn as targets)."""
    vvd: VVDTrace | None = None
    """The viewpoint decision, when one was made."""

    @property
    def key(self) -> tuple[str, int]:
        """(episode_id, subtask_index)."""
        return self.episode_id, self.subtask_index


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """Everything one episode produced: the unit written atomically to ``episodes/``."""

    episode_id: str
    """The episode."""
    scene: str
    """Its scene."""
    results: list[SubtaskResult]
    """One per subtask, in subtask order."""
    decisions: list[DecisionRecord] = field(default_factory=list)
    """Every VLM call, in call order."""
    traces: list[SubtaskTrace] = field(default_factory=list)
    """One per subtask, in subtask order."""
    error: str | None = None
    """Why the episode failed as a whole (its remaining subtasks are recorded as errors); None otherwise."""

    def __post_init__(self) -> None:
        for name in ("results", "decisions", "traces"):
            stray = [r.episode_id for r in getattr(self, name) if r.episode_id != self.episode_id]
            _check(
                not stray,
                name,
                f"records of episode '{stray[0] if stray else ''}' in episode '{self.episode_id}'",
            )
        indices = [r.subtask_index for r in self.results]
        _check(indices == sorted(set(indices)), "results", f"subtask indices must increase, got {indices}")

    @property
    def failed(self) -> bool:
        """The episode failed as a whole or one of its subtasks ended by an error."""
        return self.error is not None or any(r.error is not None for r in self.results)


# ---------------------------------------------------------------- JSON conversion


def to_json(value: Any, where: str = "") -> Any:
    """A record (or any nesting of dataclasses, lists, dicts, numpy values) as plain JSON values.

    Non-finite floats are refused, naming the field: JSON has no NaN.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: to_json(getattr(value, f.name), _join(where, f.name)) for f in dataclasses.fields(value)
        }
    if isinstance(value, dict):
        return {str(k): to_json(v, _join(where, str(k))) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [to_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        if not math.isfinite(value):
            raise RecordError(None, f"non-finite number {value}", field=where)
        return float(value)
    if value is None or isinstance(value, str):
        return value
    raise RecordError(None, f"cannot store a {type(value).__name__} as JSON", field=where)


def from_json(cls: type, raw: Any, *, file: str | Path | None = None, where: str = "") -> Any:
    """Build a record of type ``cls`` from plain JSON, checking every field's type.

    A wrong or missing field raises :class:`RecordError` naming the file and field path.
    """
    try:
        return _convert(cls, raw, where)
    except RecordError as error:
        raise RecordError(file, error.message, field=error.field) from None
    except (TypeError, ValueError) as error:
        raise RecordError(file, str(error), field=where or None) from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _convert(kind: Any, raw: Any, where: str) -> Any:
    origin = typing.get_origin(kind)
    if kind is Any:
        return raw
    if origin in (types.UnionType, typing.Union):
        options = typing.get_args(kind)
        if raw is None and type(None) in options:
            return None
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return _convert(option, raw, where)
            except RecordError as error:
                errors.append(error.message)
        raise RecordError(None, "; ".join(errors), field=where)
    if origin is list:
        if not isinstance(raw, list):
            raise RecordError(None, f"expected a list, got {type(raw).__name__}", field=where)
        (item,) = typing.get_args(kind)
        return [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(raw)]
    if origin is dict:
        if not isinstance(raw, dict):
            raise RecordError(None, f"expected an object, got {type(raw).__name__}", field=where)
        _, item = typing.get_args(kind)
        return {str(k): _convert(item, v, _join(where, str(k))) for k, v in raw.items()}
    if dataclasses.is_dataclass(kind):
        if not isinstance(raw, dict):
            raise RecordError(None, f"expected an object, got {type(raw).__name__}", field=where)
        hints = typing.get_type_hints(kind)
        fields = {f.name: f for f in dataclasses.fields(kind)}
        unknown = sorted(set(raw) - set(fields))
        if unknown:
            raise RecordError(None, f"unknown field '{unknown[0]}'", field=where or None)
        values = {}
        for name, spec in fields.items():
            if name not in raw:
                if spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
                    raise RecordError(None, "missing", field=_join(where, name))
                continue
            values[name] = _convert(hints[name], raw[name], _join(where, name))
        try:
            return kind(**values)
        except RecordError as error:
            raise RecordError(None, error.message, field=_join(where, error.field or "")) from None
    if kind is bool:
        if not isinstance(raw, bool):
            raise RecordError(None, f"expected true/false, got {raw!r}", field=where)
        return raw
    if kind is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise RecordError(None, f"expected an integer, got {raw!r}", field=where)
        return raw
    if kind is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise RecordError(None, f"expected a finite number, got {raw!r}", field=where)
        return float(raw)
    if kind is str:
        if not isinstance(raw, str):
            raise RecordError(None, f"expected a string, got {raw!r}", field=where)
        return raw
    raise RecordError(None, f"unsupported field type {kind!r}", field=where)
