"""Every hyperparameter and threshold, in one place, with the paper's defaults.

The paper's table (supplementary, "Hyper-parameters"): radii R = [0.5, 0.75] m,
camera height h = 1.5 m, success threshold d = 0.25 m, K = 20 samples,
adjacency distance theta = 3.5 m, obstruction distance tau = 0.05 m, top-k = 20
related objects, hfov 120 degrees, 1280x1280 images, 512x512 image prompts.
Other graph-construction values follow ConceptGraphs / 3D-Mem.

A config is built from defaults, then a JSON or TOML file, then ``--set
section.field=value`` overrides (values parsed as JSON, else kept as text).
Each section is a pydantic dataclass (:func:`config_section`): a value must
already have its field's type (no bool for a number, no text for a number, a
Literal only its values), except that an int sets a float and a list sets a
tuple; unknown keys are rejected, and so is a bad assignment. The docstring
under a field is its description (``__pydantic_fields__[name].description``).

The perception section is the perception plugin's: ``plugin``,
``min_mask_pixels`` and ``seed``, plus the options the plugin declares as its
``config_class`` (a :func:`config_section` subclass of :class:`PerceptionConfig`),
set as ``perception.<option>`` like any other key.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from annotated_types import Ge, Gt, Le, MinLen
from pydantic import BeforeValidator, ConfigDict, ValidationError
from pydantic.dataclasses import dataclass as pydantic_dataclass

from .entry_points import PERCEPTION_GROUP, PluginError, load_plugin
from .names import (  # noqa: F401 (re-exported: the package reads its vocabularies from here)
    CACHE_POLICIES,
    DEFAULT_PROTOCOL,
    DEFAULT_STOP_AFTER,
    GRAPH_VARIANTS,
    QUESTION_TEMPLATES,
    REPLAY_MODES,
    SUCCESS_RULES,
    CachePolicy,
    GraphVariant,
    QuestionTemplate,
    ReplayMode,
    SuccessRule,
)

SECTION_RULES = ConfigDict(
    strict=True, extra="forbid", validate_assignment=True, use_attribute_docstrings=True
)
"""How every section validates: strict types, unknown keys rejected, assignments checked, field docstrings
kept as descriptions."""

Section = TypeVar("Section", bound=type)


def config_section(cls: Section) -> Section:
    """``cls`` as a pydantic dataclass validated by :data:`SECTION_RULES` (a perception plugin decorates its
    ``config_class`` with it)."""
    return pydantic_dataclass(cls, config=SECTION_RULES)


def _list_as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


FloatTuple = Annotated[tuple[float, ...], BeforeValidator(_list_as_tuple)]
"""A tuple of floats, also set by a JSON or TOML list."""
TextTuple = Annotated[tuple[str, ...], BeforeValidator(_list_as_tuple)]
"""A tuple of strings, also set by a JSON or TOML list."""

# The range of every key is part of its type: a value outside it is a ConfigError naming the key, the
# value and the range (:func:`declared_range`), before a run reads or sends anything.
Positive = Annotated[float, Gt(0)]
"""A length, size or time: > 0."""
NonNegative = Annotated[float, Ge(0)]
"""A margin, weight or wait that may be 0: >= 0."""
Fraction = Annotated[float, Ge(0), Le(1)]
"""A probability, overlap or share: in [0, 1]."""
Count = Annotated[int, Ge(1)]
"""A count, size or stride: >= 1."""
CountOrZero = Annotated[int, Ge(0)]
"""A count that may be 0 (retries, a cap that may allow none): >= 0."""
Seed = Annotated[int, Ge(0)]
"""A random seed (numpy's generators take no negative seed): >= 0."""
Name = Annotated[str, MinLen(1)]
"""A name, model id, URL or path: not empty."""
Lengths = Annotated[tuple[Positive, ...], BeforeValidator(_list_as_tuple), MinLen(1)]
"""One or more lengths, each > 0, also set by a JSON or TOML list."""
Names = Annotated[tuple[Name, ...], BeforeValidator(_list_as_tuple), MinLen(1)]
"""One or more names, also set by a JSON or TOML list."""

RoomSource = Literal["observed", "ground-truth", "none"]
"""Where the rooms of the graph's objects (and of the prompts) come from (``PerceptionConfig.rooms``)."""
ROOM_SOURCES: tuple[str, ...] = typing.get_args(RoomSource)

DEFAULT_PERCEPTION_PLUGIN = "gt"


@config_section
class PerceptionConfig:
    """The core keys of the perception section; a plugin's ``config_class`` subclasses it with its options."""

    plugin: Name = DEFAULT_PERCEPTION_PLUGIN
    """Perception plugin: the name of an entry point of group ``msgnav_replay.perception``."""
    min_mask_pixels: Count = 60
    """Detections with fewer mask pixels are dropped."""
    seed: Seed = 0
    """Seed of the plugin's noise."""
    rooms: RoomSource | None = None
    """Where the objects' rooms come from (paper supplementary: rooms are recognised per frame):
    ``observed``, each frame's room recognised from what the frame shows (the plugin's own
    ``recognise_room``, else ``msgnav_replay.perception.recognise_room`` over the frame's detections);
    ``ground-truth``, the dataset's rooms, as the ``gt`` plugin reads them (for analysis: ground truth);
    ``none``, no rooms in the graph or the prompts. None: :func:`default_room_source` of the model, which
    the run resolves and records (``ground-truth`` only for a model declaring ``sees_ground_truth``)."""
    room_types: Names = (
        "bathroom",
        "bedroom",
        "dining room",
        "hallway",
        "kitchen",
        "living room",
        "office",
    )
    """Room types the ``observed`` recogniser chooses from (HM3D's common room types)."""
    room_margin: NonNegative = 0.01
    """The ``observed`` recogniser names a frame's room only when its score leads the runner-up's by at
    least this much (else None: unsure); on the sample, 0.01 leaves about a fifth of the frames unnamed and
    names 55% of the others right (51% of all at 0)."""


def default_room_source(sees_ground_truth: bool) -> RoomSource:
    """``PerceptionConfig.rooms`` when unset: ``ground-truth`` for a model given ground truth (an oracle,
    ``local/oracle``), else ``observed``; no other model may see the dataset's rooms."""
    return "ground-truth" if sees_ground_truth else "observed"


def perception_config_class(plugin: str) -> type[PerceptionConfig]:
    """The perception section of ``plugin``: its class's ``config_class``, else :class:`PerceptionConfig`.

    Raises:
        PluginError: no such plugin (or several), or its ``config_class`` is not a :func:`config_section`
            subclass of :class:`PerceptionConfig`.
    """
    plugin_class, source = load_plugin(PERCEPTION_GROUP, plugin)
    section = getattr(plugin_class, "config_class", PerceptionConfig)
    made_here = getattr(section, "__pydantic_config__", None) == SECTION_RULES
    if not (isinstance(section, type) and issubclass(section, PerceptionConfig) and made_here):
        raise PluginError(
            f"perception plugin '{plugin}' ({source.target}): its config_class must be a subclass of "
            "msgnav_replay.config.PerceptionConfig decorated with @config_section"
        )
    return section


def default_perception() -> PerceptionConfig:
    """The default plugin's section with its defaults."""
    return perception_config_class(DEFAULT_PERCEPTION_PLUGIN)()


@config_section
class GraphConfig:
    variant: GraphVariant = "m3dsg"
    """M3DSG (image edges), node-only (no edges) or text (ConceptGraphs-style text relations); paper
    Table 4."""
    adjacency_distance: Positive = 3.5
    """theta: objects seen together with centres closer than this get an edge (m)."""
    voxel_size: Positive = 0.05
    """Voxel size of object point clouds and of the overlap test (m)."""
    depth_min: NonNegative = 0.1
    depth_max: Positive = 8.0
    """Depth range kept when lifting masks (m)."""
    lift_stride: Count | None = None
    """Pixel stride when lifting masks; None = per detection, the largest stride whose pixel footprint at the
    detection's median depth is at most half a voxel (voxel down-sampling then loses almost nothing)."""
    dbscan_eps: Positive = 0.1
    dbscan_min_points: Count = 10
    """DBSCAN denoising of each detection's points (the largest cluster is kept)."""
    min_points: Count = 10
    """Detections with fewer points after denoising are dropped."""
    match_overlap: Fraction = 0.25
    """Minimum fraction of a detection's points within one voxel of an object's points to match it."""
    match_semantic_weight: NonNegative = 1.0
    """Weight of category/feature similarity in the match score (score = overlap + weight * similarity)."""
    match_threshold: NonNegative = 0.8
    """Minimum match score; with the defaults a same-category detection needs overlap >= match_overlap and one
    labelled with another category needs overlap >= 0.8."""
    merge_interval: CountOrZero = 20
    """Every this many frames, merge global objects that overlap strongly and agree in category (0: never)."""
    merge_overlap: Fraction = 0.5
    """Periodic merge: minimum overlap (either direction) of two same-category objects."""
    min_detections: Count = 2
    """Objects detected fewer times are dropped at a periodic merge once they are old enough."""
    max_object_points: Count = 5000
    """Points kept per object (voxel down-sampled further if needed)."""
    text_contact: NonNegative = 0.1
    """Text variant: vertical gap (m) up to which a stacked object is "on" the one below."""
    text_next_to: NonNegative = 0.5
    """Text variant: footprint gap (m) up to which two objects are "next to" each other (else "near")."""
    initial_vocabulary: Literal["scannet200", "scene"] = "scannet200"
    """The initial detection vocabulary: ``scannet200``, ScanNet-200's class names (the paper, 3.3.2);
    ``scene``, the categories of the scene's own annotated objects (privileged: ground truth of what the
    scene holds), as the public code's ``class_set: hm3d`` gives its detector HM3D's categories."""
    inclusion_radius: Positive | None = None
    """Detections whose points lie farther than this from the camera (median distance, m) are dropped
    before they become objects, as the public code's ``obj_include_dist`` (3.5 m). None: resolved by the run
    from the dataset (``resolve_admission``): 3.5 m on recorded datasets (imported scans), none on the
    procedural ones (their views are clean to ``depth_max``); the manifest records the value used."""
    background_categories: TextTuple = ("wall", "floor", "ceiling")
    """Detections of these categories never become objects (the public code's ``skip_bg``): on recorded
    scans walls and floors are seen beside everything and would be hub nodes of the graph. The procedural
    datasets have no such objects. Set ``[]`` to keep them."""
    max_box_fraction: Fraction | None = None
    """Detections whose mask box covers more than this fraction of the image are dropped (the public code:
    0.5); None keeps them (the paper gives no such filter)."""


@config_section
class KSSConfig:
    enabled: bool = True
    """Key Subgraph Selection; off sends the full graph (``--no-kss``)."""
    top_k: Count = 20
    """|O_rel|: related objects the focus step selects."""
    max_images: CountOrZero | None = None
    """Cap on key images per query; None (the paper: Algorithm 1 runs until every key edge is covered) sets
    none. With a cap Algorithm 1 stops after this many images and the rest of U keeps no image, though
    Prompt 1 says every neighbour is shown with its images: the summary counts the queries it cut
    (``kss.capped_queries``)."""
    no_kss_images: Literal["all", "cover"] = "all"
    """With KSS off: every image of the graph (the unpruned M3DSG, as the paper's ablation) or a greedy
    cover of every edge (each relation shown once)."""
    self_edges: bool = False
    """Algorithm 1 also covers an (o, o) pair per focus object, shown by every frame that detected it, as
    the public code's (a, a) edge per detection: each focus object gets one of its images, an isolated one
    included. Off, as the paper's E (o_x != o_y): a focus object without an edge gets no image."""


@config_section
class PromptConfig:
    templates_dir: Name | None = None
    """A folder of templates that replaces or overrides the bundled ones (by file name)."""
    image_size: Count = 512
    """Image prompt resolution (square, pixels)."""
    image_goal_centre_cue: bool = True
    """An image goal's prompts say the target is the object near the centre of the goal image, as the
    public code's prompts do (a goal image shows more than its target); the paper's prompts do not say."""
    jpeg_quality: Annotated[int, Ge(0), Le(100)] = 90
    """JPEG quality (0-100) of prompt images."""
    overlay_ids: bool = False
    """Draw object ids on prompt images."""


@config_section
class VLMConfig:
    model: Name = "local/semantic"
    """Any model id litellm accepts (``openai/gpt-4o-2024-08-06``, ``dashscope/qwen-vl-max``,
    ``openai/<name>`` with ``api_base``), or an embedded local provider ``local/<name>``."""
    api_base: Name | None = None
    """Base URL of an OpenAI-compatible server (e.g. ``http://127.0.0.1:8000/v1`` for vLLM or llama.cpp)."""
    api_key_env: Name | None = None
    """Environment variable holding the API key; default: the provider's usual one (e.g. OPENAI_API_KEY).
    A server at ``api_base`` needs none."""
    temperature: Annotated[float, Ge(0), Le(2)] = 0.0
    top_p: Fraction = 1.0
    max_tokens: Count = 256
    seed: Seed | None = 0
    """Generation parameters: they change the output, so they are part of the reply cache key."""
    system_prompt: Name | None = None
    """A system message sent before every prompt (part of the cache key); None sends none."""
    image_layout: Literal["after-text", "interleaved"] = "after-text"
    """Where a prompt's images go in its message (part of the cache key): ``after-text``, the whole text
    then each image after an "Image i:" label; ``interleaved``, as the public code lays them out, image i
    right after the first line of the text that starts with "Image i" (an image no line starts with goes
    after the text, labelled)."""
    timeout_s: Positive = 60.0
    """Per-request timeout (s); not part of the cache key."""
    max_retries: CountOrZero = 4
    """Retries after rate limits, 5xx, timeouts and dropped connections."""
    backoff_s: NonNegative = 1.0
    """First backoff; doubled each retry, with jitter."""
    max_retry_after_s: NonNegative = 60.0
    """A server's ``Retry-After`` (or ``retry-after-ms``) lengthens the wait before a retry up to this (s)."""
    max_concurrency: Count = 4
    """Requests in flight at once per client."""
    repair_retries: CountOrZero = 1
    """Re-asks that tell the model what was wrong with an invalid answer."""
    max_invalid_rate: Fraction | None = 0.2
    """Stop a run (exit 2, the template named) once a template's answers that stayed invalid after their
    repairs exceed this share of its calls, counted over the episodes finished in this invocation once it
    has ``invalid_rate_min_calls`` calls; None: never. What was paid stays in the cache."""
    invalid_rate_min_calls: Count = 10
    """Calls of a template before ``max_invalid_rate`` is applied to it."""
    cache_policy: CachePolicy = "read-write"
    """read-write; read-only (a miss is an error: deterministic tests and CI); refresh (ignore hits, store
    replies); off."""
    cache_dir: Name | None = None
    """Default: $MSGNAV_CACHE_DIR, else the per-user cache folder (``cache stats`` prints which)."""
    epoch: CountOrZero = 0
    """Which repeat of the run this is (``eval --epochs``): from 1 on part of the reply cache key, so each
    epoch samples its own replies and replays them exactly."""
    price_in_per_mtok: NonNegative | None = None
    price_out_per_mtok: NonNegative | None = None
    """USD per million prompt and reply tokens, for a model litellm cannot price (a local server): what
    ``--max-cost`` and the estimate count, instead of litellm's prices. Give both or neither."""
    cache_file: Name | None = None
    """A reply cassette (``cache export``'s JSON lines, ``.gz`` optional) read in front of the cache folder
    and never written: with ``read-only``, a run that needs nothing else (a CI fixture)."""


@config_section
class ReasoningConfig:
    avu: bool = True
    """Adaptive Vocabulary Update."""
    clr: bool = True
    """Closed-Loop Reasoning: decision memory in later prompts."""
    verify: bool = True
    """Task-completion verification before a target ends the subtask."""
    verify_steps: Count = 3
    """Views of this many last steps go into the verification prompt (``verify_views="recent"``)."""
    verify_views: Literal["candidate", "recent"] = "candidate"
    """What verification looks at. MSGNav verifies over its last steps' observations (the public code: after
    walking to the target, the last ``frames_to_check`` = 5 steps); a replay verifies before the final leg,
    whose views it has not yet observed, so ``candidate`` shows the recorded views in which the candidate's
    box is largest (what the agent saw of it, from any time, at most verify_steps * max_current_views), and
    ``recent`` the views of the last verify_steps steps (stations) wherever the agent stands. The prompt's
    text says which of the two it shows."""
    max_frontier_images: Count = 8
    """Frontier images in the explore_frontier prompt (frontiers in the loop's order, nearest first)."""
    frontier_memory: bool = True
    """The explore_frontier prompt carries CLR's decision memory (the paper, Eq. 5); the public code's
    frontier prompt has none."""
    frontier_fallback: Literal["first", "random"] = "first"
    """The frontier taken when explore_frontier's answer stays unusable after its repairs: ``first``, the
    first frontier shown (the nearest); ``random``, one drawn from the call's reply-cache key and ``seed``
    (the public code's random frontier, the same on every re-run)."""
    answer_set: Literal["key-subgraph", "listed"] = "key-subgraph"
    """Which ``Object <id>`` answers of find_target are valid: ``key-subgraph``, only the key subgraph's
    objects (KSS, Algorithm 1; the public code); ``listed``, any object listed in an image of the prompt,
    the current views' included."""
    view_labels: Literal["key", "all", "none"] = "key"
    """What the current views of find_target list: ``key``, the key subgraph's objects in them (the
    answers that are valid); ``all``, every graph object detected in them; ``none``, no object (the public
    code's unlabeled egocentric views)."""
    max_current_views: Count = 7
    """Current views in the find_target prompt (MSGNav takes 7 views per step)."""
    verify_names_category: bool = False
    """The verify prompt names the candidate ("The agent went to Object N (category)"). Off, as Prompt 4 of
    the paper: the prompt gives no identity and the model judges from the views alone whether they show the
    target."""


@config_section
class NavigationConfig:
    occupancy_resolution: Positive = 0.1
    """Cell size of the explored-area grid (m)."""
    obstacle_height_min: NonNegative = 0.15
    obstacle_height_max: Positive = 1.8
    """Points in this height band above the floor are obstacles (m)."""
    frontier_min_cells: Count = 5
    """Frontier clusters smaller than this are dropped."""
    scene_voxel_size: Positive = 0.05
    """Voxel of the explored scene point cloud (m); at 0.05 a wall's voxel centres leave no gap a ray can
    pass through at the VVD's tau = 0.05."""
    depth_stride: Count = 4
    """Every this many pixels (rows and columns) of a depth image is back-projected into the explored map."""
    depth_min: NonNegative = 0.1
    depth_max: Positive = 5.0
    """Depth range (m) integrated into the explored map; farther readings are left unknown."""
    explore_step_budget: Count | None = None
    """Steps per subtask in explore mode; None = max(50, 2 * sqrt(scene area))."""
    walk_step_length: Positive = 1.0
    """Metres the agent walks in one step off the nav graph (the final leg to a viewpoint, the way back onto
    the nav graph in explore mode): each such step costs one step of the budget, as MSGNav's agent steps
    about a metre at a time."""
    surface_fill_spacing: Positive = 0.05
    """The scene surfaces are filled between neighbouring depth samples (every ``depth_stride`` pixels) that
    lie on one surface, with points at most this far apart (m), so a wall leaves no gap between its samples
    for a VVD ray to pass through; one scene voxel by default (neighbouring points fall in the same or
    adjacent voxels)."""
    surface_max_stretch: Positive = 6.0
    """Three neighbouring depth samples lie on one surface (and are joined) when they are at most this many
    times farther apart than on a surface facing the camera (stride * depth / focal length): 6 joins
    surfaces tilted up to 80 degrees away from the camera and leaves a depth edge (an object's silhouette
    against the wall behind it) open."""


@config_section
class VVDConfig:
    enabled: bool = True
    """Visibility-based Viewpoint Decision; off stops at the nearest traversable point (``--no-vvd``)."""
    radii: Lengths = (0.5, 0.75)
    """R: candidate circle radii around the target centroid (m)."""
    num_angles: Count = 20
    """K: candidates per circle."""
    widen_step: Positive = 0.25
    """When no candidate of the rings R is traversable (a target amid furniture), the rings R + k * this
    (k = 1, 2, ...) are tried before the fallback (m)."""
    max_widenings: CountOrZero = 4
    """At most this many widenings (k) before the fallback; 0 falls back at once, as the paper writes it."""
    camera_height: Positive | None = None
    """h: camera height of the candidates above the floor (m); None = the dataset's ``camera_height``
    (dataset.json: the height its views were recorded at, the agent's camera; the sample's is the paper's
    1.5 m, an imported GOAT-Bench scene's 1.31 m)."""
    obstruction_distance: NonNegative = 0.05
    """tau: a ray is blocked where it passes closer than this to a scene point (m)."""
    ray_end_margin: NonNegative | None = None
    """m: each ray is tested from m after the viewpoint to m before the target point (m); None = tau, as the
    paper writes it. The public code trims 3 tau (0.15 m), which keeps a ray that meets the target's surface
    at a grazing angle from being blocked by the target's own neighbouring points."""
    snap_candidates: bool = False
    """Before falling back (no traversable candidate, or all score 0), score the untraversable candidates
    moved to their nearest navigable points and take the best of them if it scores above 0, as the public
    code does; off: fall back at once, as the paper writes it."""
    occluders: Literal["scene", "objects"] = "scene"
    """What blocks a ray: ``scene``, the surfaces the agent observed (its depth frames, filled between
    samples, at the scene voxel); ``objects``, only the graph objects' point clouds (the target's included),
    as the public code does."""
    traversability: Literal["navmap", "explored"] = "navmap"
    """Which candidates are traversable: ``navmap``, the dataset's nav map (the part the agent can reach);
    ``explored``, the explored map's observed free cells, as the public code does (the agent still walks
    on the nav map, to the reachable point nearest the viewpoint)."""
    fallback: Literal["nearest", "bbox-corner"] = "nearest"
    """Where to go when no candidate scores: ``nearest``, the traversable point nearest the target's
    centroid (the paper); ``bbox-corner``, the traversable point nearest the middle of the target's
    bounding-box bottom edge closest to the agent, as the public code does."""
    max_target_points: Count = 1000
    """Target points scored (seeded sub-sample)."""
    seed: Seed = 0


@config_section
class ScoringConfig:
    success_rule: SuccessRule = "stop"
    """When a subtask succeeds: ``stop`` (GOAT-Bench: the agent stopped within the success distance) or
    ``any-stop`` (the public code: the distance where the subtask ended, STOP or not). ``overall.sr`` follows
    it; the summary gives SR under both (``sr_stop``, ``sr_any_stop``), and ``score --success-rule``
    re-scores a run under the other."""


@config_section
class MSGNavConfig:
    perception: PerceptionConfig = field(default_factory=default_perception)
    graph: GraphConfig = field(default_factory=GraphConfig)
    kss: KSSConfig = field(default_factory=KSSConfig)
    prompts: PromptConfig = field(default_factory=PromptConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    reasoning: ReasoningConfig = field(default_factory=ReasoningConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    vvd: VVDConfig = field(default_factory=VVDConfig)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    seed: Seed = 0
    replay_cache: bool = True
    """Reuse the work that does not depend on the VLM's replies (a frame's lifted detections, its part of the
    explored map, the ground truth it shows): computed once per run in memory and kept on disk beside the
    reply cache for later runs (``replay/`` in its folder; ``cache stats``, ``cache prune --replay``); and a
    whole episode read back from there when its code, configuration, templates, dataset and every reply it
    read are those of a run before (the episode memo, ``replay._episode_memo``). Results are identical
    either way; false computes everything every time."""
    protocol: Name = DEFAULT_PROTOCOL
    """The name of the protocol profile the configuration was built from (``--protocol NAME`` loads
    ``configs/NAME.toml``, which sets it); recorded in the manifest, the summary and the report."""

    def to_dict(self) -> dict[str, Any]:
        """{section: {key: value}} and the top-level keys, as :func:`config_from_dict` reads them back."""
        return dataclasses.asdict(self)


def with_room_source(config: MSGNavConfig, sees_ground_truth: bool) -> MSGNavConfig:
    """``config`` with ``perception.rooms`` resolved: kept when set, else :func:`default_room_source` (a
    copy; ``config`` is not changed)."""
    if config.perception.rooms is not None:
        return config
    perception = dataclasses.replace(config.perception, rooms=default_room_source(sees_ground_truth))
    return dataclasses.replace(config, perception=perception)


class ConfigError(ValueError):
    """A bad config file or override, naming the source and the key."""


SECTIONS: dict[str, type] = {
    name: info.annotation
    for name, info in MSGNavConfig.__pydantic_fields__.items()
    if dataclasses.is_dataclass(info.annotation)
}
"""{section name: its class} (the perception section's is its plugin's subclass of PerceptionConfig)."""
TOP_LEVEL_KEYS: tuple[str, ...] = tuple(
    name for name in MSGNavConfig.__pydantic_fields__ if name not in SECTIONS
)


def _merge_layer(layer: Mapping[str, Any], source: str, raw: dict[str, Any], sources: dict[str, str]) -> None:
    """Merge one layer ({section: {key: value}} and top-level keys) into ``raw``; ``sources`` remembers which
    layer set each dotted key."""
    for name, value in layer.items():
        if name in SECTIONS and isinstance(value, Mapping):
            if not isinstance(raw.get(name), dict):
                raw[name] = {}
            for key, item in value.items():
                raw[name][key] = item
                sources[f"{name}.{key}"] = source
        else:
            raw[name] = value
            sources[name] = source


RANGE_PROBLEMS = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal", "too_short", "string_too_short"}
)
"""pydantic's error types for a value outside its key's declared range."""


def _constraints(annotation: Any) -> list[Any]:
    """The annotated_types constraints anywhere in ``annotation`` (inside Annotated, unions and tuples)."""
    found = []
    if typing.get_origin(annotation) is Annotated:
        found += [item for item in annotation.__metadata__ if isinstance(item, Gt | Ge | Le | MinLen)]
    for argument in typing.get_args(annotation):
        if argument is not Ellipsis:
            found += _constraints(argument)
    return found


def declared_range(kind: type, key: str) -> str:
    """The range the type of ``kind``'s field ``key`` declares, in words: ``a value > 0``, ``a value in [0,
    1]``, ``a non-empty text``, ``1 or more values, each > 0``."""
    info = kind.__pydantic_fields__[key]
    constraints = [*info.metadata, *_constraints(info.annotation)]
    lower = next((c for c in constraints if isinstance(c, Gt | Ge)), None)
    upper = next((c for c in constraints if isinstance(c, Le)), None)
    if lower is not None and upper is not None:
        opening, low = ("(", lower.gt) if isinstance(lower, Gt) else ("[", lower.ge)
        numbers = f"in {opening}{low:g}, {upper.le:g}]"
    elif lower is not None:
        numbers = f"> {lower.gt:g}" if isinstance(lower, Gt) else f">= {lower.ge:g}"
    else:
        numbers = ""
    length = next((c.min_length for c in constraints if isinstance(c, MinLen)), None)
    if length is not None and not numbers:
        return "a non-empty text"
    if length is not None:
        return f"{length} or more values, each {numbers}"
    return f"a value {numbers}"


def _describe(
    error: ValidationError, section: str, title: str, kind: type, sources: dict[str, str], source: str
) -> list[str]:
    """One line per problem of ``error`` (raised building ``kind``, the section ``section`` called
    ``title``), naming the layer that set the key and the dotted key; an unknown key lists the valid ones."""
    lines = []
    for problem in error.errors():
        key, *rest = problem["loc"] or ("",)
        dotted = f"{section}.{key}" if section else str(key)
        path = dotted + "".join(f"[{i}]" for i in rest if isinstance(i, int))
        where, value = sources.get(dotted, source), problem["input"]
        got = f"got {type(value).__name__} ({value!r})"
        if problem["type"] == "unexpected_keyword_argument":
            valid = ", ".join(kind.__pydantic_fields__)
            lines.append(f"{where}: unknown config key '{dotted}' (valid keys of {title}: {valid})")
        elif problem["type"] in RANGE_PROBLEMS and key in kind.__pydantic_fields__:
            lines.append(
                f"{where}: '{path}' = {value!r} is out of range: expected {declared_range(kind, key)}"
            )
        elif problem["type"] == "tuple_type":
            lines.append(f"{where}: '{path}' expects a list, {got}")
        elif problem["msg"].startswith("Input should be "):
            expected = problem["msg"].removeprefix("Input should be ")
            lines.append(f"{where}: '{path}' expects {expected}, {got}")
        else:
            lines.append(f"{where}: '{path}': {problem['msg']}")
    return lines


def _build_section(
    name: str, values: dict[str, Any], sources: dict[str, str], source: str
) -> tuple[Any, list[str]]:
    """The section ``name`` built from ``values`` (the perception section as its plugin's class), or the
    lines that say what is wrong."""
    kind, title = SECTIONS[name], f"[{name}]"
    plugin = values.get("plugin", DEFAULT_PERCEPTION_PLUGIN)
    if name == "perception" and isinstance(plugin, str):
        try:
            kind = perception_config_class(plugin)
        except PluginError as error:
            return None, [f"{sources.get('perception.plugin', source)}: 'perception.plugin': {error}"]
        title = f"[perception] with plugin '{plugin}'"
    try:
        return kind(**values), []
    except ValidationError as error:
        return None, _describe(error, name, title, kind, sources, source)


def _build(raw: dict[str, Any], sources: dict[str, str], source: str) -> MSGNavConfig:
    """The config of the merged layers ``raw``; a :class:`ConfigError` lists every problem."""
    problems, values = [], {}
    for name, value in {"perception": {}, **raw}.items():  # the plugin is resolved here, even by default
        where = sources.get(name, source)
        if name in SECTIONS and isinstance(value, Mapping):
            values[name], found = _build_section(name, dict(value), sources, source)
            problems += found
        elif name in SECTIONS:
            problems.append(f"{where}: '{name}' is a config section, not a key (set {name}.KEY=VALUE)")
        elif name in TOP_LEVEL_KEYS:
            values[name] = value
        else:
            kind = "section" if isinstance(value, Mapping) else "key"
            problems.append(
                f"{where}: unknown config {kind} '{name}' (sections: {', '.join(SECTIONS)}; "
                f"top-level keys: {', '.join(TOP_LEVEL_KEYS)})"
            )
    if not problems:
        try:
            return MSGNavConfig(**values)
        except ValidationError as error:
            problems = _describe(error, "", "the top level", MSGNavConfig, sources, source)
    raise ConfigError("; ".join(problems))


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` -> (key, value parsed as JSON, else the raw text)."""
    if "=" not in text:
        raise ConfigError(f"--set '{text}': expected key=value")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), json.loads(raw)
    except json.JSONDecodeError:
        return key.strip(), raw


def protocol_names() -> list[str]:
    """The protocol profiles shipped with the package (``configs/*.toml``, package ``msgnav_replay.configs``),
    by name."""
    folder = resources.files("msgnav_replay.configs")
    return sorted(
        entry.name.removesuffix(".toml") for entry in folder.iterdir() if entry.name.endswith(".toml")
    )


def protocol_path(protocol: str) -> Path:
    """The profile file of ``protocol``: a path to a TOML file, else the shipped ``configs/NAME.toml``.

    Raises:
        ConfigError: neither exists (the message lists the shipped names).
    """
    given = Path(protocol)
    if given.suffix == ".toml" and given.is_file():
        return given
    shipped = Path(str(resources.files("msgnav_replay.configs").joinpath(f"{protocol}.toml")))
    if shipped.is_file():
        return shipped
    raise ConfigError(
        f"--protocol {protocol}: no such profile (shipped: {', '.join(protocol_names())}; or a path to a "
        ".toml file)"
    )


def _read_layer(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
        layer = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as error:
        raise ConfigError(f"{path}: cannot read config ({error})") from None
    if not isinstance(layer, dict):
        raise ConfigError(f"{path}: expected an object of config sections, got {type(layer).__name__}")
    return layer


def load_config(
    file: str | Path | None = None,
    overrides: tuple[str, ...] | list[str] = (),
    *,
    protocol: str | None = None,
) -> MSGNavConfig:
    """Defaults, then the ``protocol`` profile (a name of :func:`protocol_names` or a path; it sets
    ``protocol`` to its name unless it names itself), then ``file`` (JSON or TOML, nested by section), then
    ``key=value`` overrides; validated once all are merged, so a ``perception.plugin`` override also
    decides which options the file may set."""
    raw: dict[str, Any] = {}
    sources: dict[str, str] = {}
    if protocol is not None:
        path = protocol_path(protocol)
        _merge_layer({"protocol": path.stem, **_read_layer(path)}, str(path), raw, sources)
    if file is not None:
        path = Path(file)
        _merge_layer(_read_layer(path), str(path), raw, sources)
    for text in overrides:
        key, value = parse_override(text)
        section, dot, name = key.partition(".")
        _merge_layer({section: {name: value}} if dot else {key: value}, f"--set {text}", raw, sources)
    return _build(raw, sources, "config")


FORMER_CORE_PERCEPTION_KEYS = frozenset(
    {
        "miss_rate", "confusion_rate", "mask_morphology_px", "depth_noise_std", "pose_drift_std",
        "label_similarity", "weights_dir", "yolo_world_weights", "sam_weights", "sam_model_type",
        "clip_model", "clip_weights", "detection_confidence", "device",
    }
)  # fmt: skip
"""Options of the built-in plugins (gt, yolo-world) that the core perception section held before plugins
declared their own: a manifest written then lists all of them."""


def config_from_dict(raw: Mapping[str, Any]) -> MSGNavConfig:
    """Rebuild a config written by :meth:`MSGNavConfig.to_dict` (e.g. from a run's manifest). A manifest
    written before plugins declared their options holds the other built-in plugin's options too
    (:data:`FORMER_CORE_PERCEPTION_KEYS`); those the run's plugin does not declare configured nothing and
    are dropped."""
    merged: dict[str, Any] = {}
    sources: dict[str, str] = {}
    _merge_layer(raw, "config", merged, sources)
    perception = merged.get("perception")
    if isinstance(perception, dict) and isinstance(perception.get("plugin", DEFAULT_PERCEPTION_PLUGIN), str):
        try:
            declared = perception_config_class(perception.get("plugin", DEFAULT_PERCEPTION_PLUGIN))
        except PluginError:
            declared = None  # reported by _build, naming the plugin
        if declared is not None:
            for key in FORMER_CORE_PERCEPTION_KEYS - set(declared.__pydantic_fields__):
                perception.pop(key, None)
    return _build(merged, sources, "config")
