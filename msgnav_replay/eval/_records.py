"""Typed records a replay run produces (DESIGN.md section 6, issue "eval").

One :class:`SubtaskResult` per subtask (a row of ``results.parquet``), one
:class:`DecisionRecord` per VLM call (a line of ``decisions.jsonl``) and one
:class:`SubtaskTrace` per subtask (what ``report.html`` draws). An
:class:`EpisodeRecord` bundles the three for one episode: it is the unit the
run folder writes atomically as each episode finishes.

The records are pydantic models: frozen, no unknown field, finite numbers only, each field documented by
the docstring under it. Built in code they validate their values and coerce numpy scalars and arrays to
JSON numbers and lists (a broken rule raises pydantic's ``ValidationError``, naming the field); read back
with :func:`from_json` every value must already have its JSON type, and a wrong or missing one raises
:class:`RecordError` naming the file and the field. :func:`to_json` gives the plain JSON values the run
folder writes. Positions are ``[x, y, z]`` in metres, world frame, y-up; the top-down plane is (x, z) as in
the nav map.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError, model_validator

EXPLORED_UNKNOWN, EXPLORED_FREE, EXPLORED_OBSTACLE = 0, 1, 2
"""Cell codes of an :class:`ExploredSnapshot` grid."""

Count = Annotated[int, Field(ge=0)]
"""A count or a 0-based index: an integer >= 0."""
Name = Annotated[str, Field(min_length=1)]
"""A non-empty string (ids, names)."""
Metres = Annotated[float, Field(ge=0)]
"""A length or distance in metres, >= 0."""
Position = list[float]
"""[x, y, z] in metres (world frame)."""

RecordT = TypeVar("RecordT", bound="Record")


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
    """A rule between fields of a record: a :class:`RecordError` naming field ``name`` unless it holds."""
    if not condition:
        raise RecordError(None, message, field=name)


class Record(BaseModel):
    """The base of the run records: immutable, no unknown field, finite numbers, documented fields."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, use_attribute_docstrings=True)


class SubtaskResult(Record):
    """The outcome of one subtask: a row of ``results.parquet``."""

    episode_id: Name
    """Episode the subtask belongs to."""
    subtask_index: Count
    """Position of the subtask in its episode (0-based)."""
    goal_type: Name
    """``object``, ``description`` or ``image``."""
    goal_category: str
    """Ground-truth category of the goal (kept for analysis, never shown to the agent)."""
    success: bool
    """The agent stopped (``stopped``) with distance_to_goal < success_distance of the run."""
    spl: Annotated[float, Field(ge=0, le=1)]
    """Success weighted by path length, S * L* / max(L*, L), in [0, 1]."""
    distance_to_goal: Metres | None
    """Geodesic distance (m) on the nav map from the final position to the nearest goal viewpoint;
    None when it could not be measured (an error before the agent had a position), counted as a failure."""
    stopped: bool = False
    """The agent ended the subtask itself, at a target it chose (Habitat's STOP action). A subtask that ran
    out of route or steps fails wherever it ended, as in Habitat, where success requires calling STOP."""
    path_length: Metres
    """L: length (m) of the path the agent took (stations visited, then the final leg)."""
    shortest_path_length: Metres
    """L*: geodesic distance (m) from the subtask's start to the nearest goal viewpoint."""
    chosen_object_id: int | None = None
    """Graph object the agent settled on as the target; None if it chose none."""
    chosen_category: str | None = None
    """Category of the chosen graph object."""
    target_ids: list[int] = []
    """Ground-truth instance ids that satisfy the goal."""
    target_seen: bool = False
    """A graph object matched to a target instance existed at some step."""
    target_chosen: bool = False
    """The chosen graph object matched a target instance."""
    steps: Count = 0
    """Decision steps taken in the subtask."""
    vlm_calls_by_template: dict[str, int] = {}
    """VLM calls per prompt template name (cache hits included)."""
    vlm_calls: Count = 0
    """VLM calls made by the agent (cache hits included)."""
    vlm_requests: Count = 0
    """Calls that reached the provider (not answered by the cache), retries included."""
    tokens_in: Count = 0
    """Prompt tokens over the subtask's calls."""
    tokens_out: Count = 0
    """Completion tokens over the subtask's calls."""
    images_sent: Count = 0
    """Images attached to the subtask's prompts."""
    key_images: Count | None = None
    """Scene-graph images in the subtask's find_target prompts: the key images of KSS (the whole graph's
    with KSS off), not the goal image nor the current views; None in runs recorded before they were
    counted."""
    capped_queries: Count | None = None
    """find_target prompts whose key images the ``kss.max_images`` cap cut (key edges left without an
    image); None in runs recorded before they were counted."""
    cache_hits: Count = 0
    """Calls answered by the reply cache."""
    invalid_answers: Count = 0
    """Replies that could not be parsed into a valid decision."""
    repairs: Count = 0
    """Re-asks after an invalid answer."""
    fallbacks: Count = 0
    """Decisions taken by a fallback rule because no valid answer came."""
    cost_usd: Annotated[float, Field(ge=0)] = 0.0
    """Price of the subtask's replies (USD; 0 for local providers): a cached reply keeps the price it was
    paid, so the figure is the same cold or warm and ``compare`` reads a lower one as better."""
    frontier_regret_m: float | None = None
    """Mean over the subtask's frontier choices of (geodesic distance to the goal after the chosen frontier
    minus the smallest such distance over the frontiers offered), m; None if no frontier was chosen."""
    frontier_choices: Count = 0
    """Number of frontier choices averaged in frontier_regret_m."""
    revisits: int = 0
    """Moves onto a station already on the subtask's path (explore mode: back-tracking)."""
    unreachable_frontiers: int = 0
    """Frontier choices the nav graph could not reach (e.g. behind a cut); exploration went on elsewhere."""
    vvd_widened: Count | None = None
    """k of the last mile's viewpoint decision: how many times its rings widened (``vvd.widen_step``)
    before a candidate was traversable; None when the subtask reached no last mile, or in runs recorded
    before it was counted."""
    vvd_fallback: bool | None = None
    """The last mile fell back to the nearest traversable point (``VVDTrace.fallback``); None when the
    subtask reached no last mile, or in runs recorded before it was counted."""
    end_reason: Name = "route-exhausted"
    """Why the subtask ended: ``verified-target``, ``route-exhausted``, ``step-budget``, ``error``, ..."""
    error: str | None = None
    """What went wrong when the subtask failed by an error; None otherwise."""
    error_source: str | None = None
    """Where the error came from: ``vlm`` (a VLM call failed after its retries) or ``replay`` (anything
    else: the dataset, a template, the program); None without an error and in runs recorded before it was
    kept."""
    rejected_targets: Count | None = None
    """Verification calls that answered no for a candidate matched to a target instance; None in runs
    recorded before it was counted."""
    failure: str | None = None
    """Why the subtask failed, one of :data:`msgnav_replay.eval.FAILURE_KINDS` (decided by
    :func:`msgnav_replay.eval.failure_kind` when the subtask is scored); None on success."""
    wall_time_s: float = 0.0
    """Wall-clock time of the subtask (s). Nondeterministic: excluded from reproducibility checks."""

    @model_validator(mode="after")
    def _scores_agree(self) -> SubtaskResult:
        _check(not (self.spl > 0 and not self.success), "spl", "must be 0 when the subtask failed")
        _check(
            (self.frontier_regret_m is None) == (self.frontier_choices == 0),
            "frontier_regret_m",
            "must be None exactly when frontier_choices is 0",
        )
        return self

    @property
    def key(self) -> tuple[str, int]:
        """(episode_id, subtask_index): identifies the subtask within a run."""
        return self.episode_id, self.subtask_index


class CallTruth(Record):
    """What the replay knew of the ground truth when a VLM call was made: recorded for the per-prompt
    diagnostics (:mod:`msgnav_replay.eval` ``template_diagnostics``), never shown to the model. Each field
    other than ``target_object_ids`` belongs to the templates its docstring names, None for the others."""

    target_object_ids: list[int] = []
    """Graph objects matched to a target instance of the subtask's goal when the call was made (for
    find_target and verify: after the step's AVU, which can add the target)."""
    key_object_ids: list[int] | None = None
    """kss_select: the objects of the key subgraph that its answer selected (Algorithm 1)."""
    shown_object_ids: list[int] | None = None
    """find_target: the objects the prompt showed (the key subgraph's and those boxed in its images)."""
    candidate_id: int | None = None
    """find_target: the object its answer named (for an image answer, the object AVU detected; None for
    Continue Exploration or nothing detected); verify: the candidate it was asked about."""
    frontier_regret_m: dict[str, float] | None = None
    """explore_frontier: per image number N shown (the answer "Frontier N"), the regret of choosing that
    frontier: its geodesic distance to the goal minus the smallest over the frontiers offered (m);
    frontiers with no finite distance are left out."""


class DecisionRecord(Record):
    """One VLM call: a line of ``decisions.jsonl``."""

    episode_id: Name
    """Episode of the call."""
    subtask_index: Count
    """Subtask of the call (0-based)."""
    step: Count
    """Decision step within the subtask (0-based)."""
    station_id: int | None
    """Station the agent stood at; None when not at a station."""
    template: Name
    """Prompt template name (``kss_select``, ``find_target``, ``explore_frontier``, ``verify``, ...)."""
    text: str
    """The rendered prompt text."""
    image_hashes: list[str] = []
    """SHA-256 hashes of the images attached, in prompt order (files under ``images/``): the prompt's
    "Image N" is ``image_hashes[N - 1]``."""
    raw_reply: str | None = None
    """The VLM's reply verbatim; None when no reply came."""
    decision: JsonValue = None
    """The parsed decision (any JSON value); None when the reply was invalid."""
    valid: bool = False
    """The reply parsed into a valid decision."""
    cache_hit: bool = False
    """Answered by the reply cache, no request made."""
    requests: Count = 0
    """Requests sent to the provider for this call (0 on a cache hit, more than 1 with retries)."""
    tokens_in: Count = 0
    """Prompt tokens."""
    tokens_out: Count = 0
    """Completion tokens."""
    latency_s: float = 0.0
    """Wall-clock latency of the call (s). Nondeterministic."""
    cost_usd: float = 0.0
    """Provider cost of the call (USD)."""
    cache_keys: list[str] = []
    """Reply-cache keys of the call's replies (the answer, then any repairs): what ``cache prune
    --keep-run`` keeps."""
    invalid_answers: Count | None = None
    """Replies of the call that could not be parsed; None in runs recorded before it was kept."""
    repairs: Count | None = None
    """Re-asks after an invalid reply; None in runs recorded before it was kept."""
    truth: CallTruth | None = None
    """The ground truth the replay knew at the call (evaluation only, never sent); None when the call's
    step failed and in runs recorded before it was kept."""
    variables: JsonValue = None
    """The template variables the prompt was rendered with (``RenderedPrompt.context``): with
    ``image_hashes``, what re-renders the call with another template (``prompts bench``); None in a
    record read back from a run folder (``context_sha256`` names them) and in runs recorded before they
    were kept."""
    provider_context: JsonValue = None
    """What the call told embedded local providers besides the prompt (``QuestionContext`` as JSON, its
    ground truth only for a provider that sees it); None as ``variables`` is."""
    context_sha256: str | None = None
    """Where a run folder keeps ``variables`` and ``provider_context`` (``contexts/SHA256.json.gz``): read
    back, the record names them here and holds None in their place (``RunFolder.with_context``); None
    where they are inline (in memory, and in runs recorded before)."""


class ExploredSnapshot(Record):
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


class TraceObject(Record):
    """A graph object at the end of the subtask."""

    object_id: int
    """Graph object id."""
    category: str
    """Its category (majority vote)."""
    position: Position
    """Its centre [x, y, z] (m)."""
    matched_instance_id: int | None = None
    """Ground-truth instance it was matched to, if any."""


class TraceStep(Record):
    """What the agent was offered, shown and answered at one decision step."""

    step: int
    """Decision step (0-based)."""
    station_id: int | None
    """Station the agent stood at."""
    position: Position
    """Agent position [x, y, z] (m)."""
    frontiers: list[Position] = []
    """Positions [x, y, z] of the frontiers offered to the VLM."""
    chosen_frontier: int | None = None
    """Index into ``frontiers`` of the one chosen; None if none was chosen."""
    frontier_images: list[int | None] = []
    """Per frontier offered, the number N of the prompt image that showed it to the VLM ("Image N: Frontier
    N" in the explore_frontier prompt, the number the VLM answers with); None for a frontier not shown.
    Empty in runs recorded before the numbers were kept."""
    image_hashes: list[str] = []
    """Key images shown to the VLM at this step (SHA-256, files under ``images/``)."""
    answers: list[str] = []
    """The VLM's answers at this step, in call order."""

    @model_validator(mode="after")
    def _chosen_is_offered(self) -> TraceStep:
        _check(
            len(self.frontier_images) in (0, len(self.frontiers)),
            "frontier_images",
            f"{len(self.frontier_images)} image numbers for {len(self.frontiers)} frontiers",
        )
        if self.chosen_frontier is not None:
            _check(
                0 <= self.chosen_frontier < len(self.frontiers),
                "chosen_frontier",
                f"index {self.chosen_frontier} outside the {len(self.frontiers)} frontiers offered",
            )
        return self


class VVDTrace(Record):
    """The visibility-based viewpoint decision (paper Algorithm 2) that ended the subtask."""

    candidates: list[Position]
    """Candidate viewpoints [x, y, z] (m)."""
    scores: list[float]
    """Visibility score of each candidate, in [0, 1]."""
    chosen: int | None
    """Index of the chosen candidate; None when VVD fell back."""
    target_position: Position | None = None
    """Centre [x, y, z] of the target the viewpoints look at."""
    fallback: str | None = None
    """Why VVD fell back to the nearest traversable point, if it did."""
    snapped: int = 0
    """The last ``snapped`` candidates are untraversable ones moved to their nearest navigable points
    (``vvd.snap_candidates``)."""
    widened: Count = 0
    """How many times the candidate rings widened by ``vvd.widen_step`` because none of the narrower
    rings' candidates was traversable."""

    @model_validator(mode="after")
    def _one_score_per_candidate(self) -> VVDTrace:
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
        return self


class SubtaskTrace(Record):
    """What the report draws for one subtask (stored in the episode's file)."""

    episode_id: str
    """Episode of the subtask."""
    subtask_index: int
    """Subtask index (0-based)."""
    scene: str
    """Scene id (its nav map is drawn underneath)."""
    start_position: Position
    """Where the subtask started [x, y, z] (m)."""
    final_position: Position
    """Where it ended [x, y, z] (m)."""
    path: list[Position] = []
    """Positions [x, y, z] in order: stations visited, then the final leg."""
    explored: list[ExploredSnapshot] = []
    """Explored-area snapshots in step order (a few are enough to show it growing)."""
    objects: list[TraceObject] = []
    """Graph objects at the end of the subtask."""
    steps: list[TraceStep] = []
    """Per decision step: frontiers offered and chosen, key images, answers."""
    chosen_object_id: int | None = None
    """Graph object chosen as the target; None if none."""
    viewpoints: list[Position] = []
    """Ground-truth goal viewpoints [x, y, z] (m)."""
    target_ids: list[int] = []
    """Ground-truth instances that satisfy the goal (objects matched to them are drawn as targets)."""
    vvd: VVDTrace | None = None
    """The viewpoint decision, when one was made."""

    @property
    def key(self) -> tuple[str, int]:
        """(episode_id, subtask_index)."""
        return self.episode_id, self.subtask_index


class EpisodeRecord(Record):
    """Everything one episode produced: the unit written atomically to ``episodes/``."""

    episode_id: str
    """The episode."""
    scene: str
    """Its scene."""
    results: list[SubtaskResult]
    """One per subtask, in subtask order."""
    decisions: list[DecisionRecord] = []
    """Every VLM call, in call order."""
    traces: list[SubtaskTrace] = []
    """One per subtask, in subtask order."""
    error: str | None = None
    """Why the episode failed as a whole (its remaining subtasks are recorded as errors); None otherwise."""

    @model_validator(mode="after")
    def _one_episode_in_subtask_order(self) -> EpisodeRecord:
        for name in ("results", "decisions", "traces"):
            stray = [r.episode_id for r in getattr(self, name) if r.episode_id != self.episode_id]
            _check(
                not stray,
                name,
                f"records of episode '{stray[0] if stray else ''}' in episode '{self.episode_id}'",
            )
        indices = [r.subtask_index for r in self.results]
        _check(indices == sorted(set(indices)), "results", f"subtask indices must increase, got {indices}")
        return self

    @property
    def failed(self) -> bool:
        """The episode failed as a whole or one of its subtasks ended by an error."""
        return self.error is not None or any(r.error is not None for r in self.results)

    def without_clocks(self) -> dict[str, Any]:
        """The record as JSON less its wall-clock fields (each call's ``latency_s``, each subtask's
        ``wall_time_s``): what two replays of the episode from the same inputs and replies write alike."""
        document = json.loads(self.model_dump_json())
        for call in document["decisions"]:
            call.pop("latency_s")
        for result in document["results"]:
            result.pop("wall_time_s")
        return document


# ---------------------------------------------------------------- JSON conversion


def to_json(value: Any, where: str = "") -> Any:
    """A record, or any nesting of records, dataclasses, dicts, lists and numpy values, as plain JSON values.

    A record is already validated (JSON types, finite numbers): it is dumped as it is. Elsewhere non-finite
    floats are refused, naming the field: JSON has no NaN.
    """
    if isinstance(value, Record):
        return value.model_dump()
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


def from_json(cls: type[RecordT], raw: Any, *, file: str | Path | None = None, where: str = "") -> RecordT:
    """Build a record of type ``cls`` from plain JSON, every field of its JSON type (strict validation:
    no string for a number, no number for a flag, no float for an integer).

    A wrong, missing or unknown field raises :class:`RecordError` naming the file and the field path
    (``where`` first, e.g. ``line 3``).
    """
    try:
        return cls.model_validate(raw, strict=True)
    except ValidationError as error:
        raise _record_error(error, file, where) from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _field_path(where: str, loc: Sequence[str | int]) -> str:
    """A pydantic location as a field path: ``where.results[0].spl``."""
    path = where
    for part in loc:
        path = f"{path}[{part}]" if isinstance(part, int) else _join(path, str(part))
    return path


_EXPECTED = {
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "float_type": "a finite number",
    "float_parsing": "a finite number",
    "finite_number": "a finite number",
    "bool_type": "true/false",
    "bool_parsing": "true/false",
    "string_type": "a string",
    "list_type": "a list",
    "dict_type": "an object",
    "model_type": "an object",
    "model_attributes_type": "an object",
}
"""What a pydantic type error expected, in the words of the run-folder messages."""


def _record_error(error: ValidationError, file: str | Path | None, where: str) -> RecordError:
    """The first problem of a validation error as one :class:`RecordError` line naming file and field."""
    detail = error.errors(include_url=False)[0]
    loc, kind, given = list(detail["loc"]), detail["type"], detail.get("input")
    context = detail.get("ctx") or {}
    cause = context.get("error")
    if isinstance(cause, RecordError):  # a rule between fields, naming its own field
        field = _field_path(where, [*loc, cause.field] if cause.field else loc)
        return RecordError(file, cause.message, field=field or None)
    if kind == "extra_forbidden":
        return RecordError(file, f"unknown field '{loc[-1]}'", field=_field_path(where, loc[:-1]) or None)
    if kind == "missing":
        message = "missing"
    elif kind in _EXPECTED:
        message = f"expected {_EXPECTED[kind]}, got {_shown(given)}"
    elif kind in ("greater_than_equal", "less_than_equal"):
        bound = context.get("ge", context.get("le"))
        message = f"must be {'>=' if kind == 'greater_than_equal' else '<='} {bound}, got {_shown(given)}"
    elif kind == "string_too_short":
        message = "must be a non-empty string"
    else:
        message = detail["msg"]
    return RecordError(file, message, field=_field_path(where, loc) or None)


def _shown(value: Any, limit: int = 60) -> str:
    """``repr`` of a rejected value, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
