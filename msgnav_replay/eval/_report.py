"""The report: an index page and one page per episode, readable offline (DESIGN.md section 6).

``report.html`` is the index: the summary and the per-goal-type table, the SR-versus-threshold curve (paper
Table 5, inline SVG) and a table of every subtask that sorts and filters (a few lines of inline script).
Beside it, ``report/episodes/EPISODE.html`` tells each episode's subtasks as stories: the goal as the agent
got it (the object's category, the description's text, the goal image), the outcome and its failure kind,
the object chosen and the target instances by name, a top-down map in the style of the paper's VVD figure
(nav map, explored area, path, graph objects, frontiers offered and chosen, the chosen target, ground-truth
viewpoints, VVD candidates coloured by visibility score), and each decision step's VLM calls with their
images and answers, objects named (``Object 12: sofa``, ``Objects 12: sofa, 3: chair``).

Images are files in ``report/images/``, each written once under its content hash: a call's images as
small WebP thumbnails (each linked to the run's full image in ``images/``) loaded as they scroll into view,
the nav maps and explored-area grids as PNG, a goal image as a larger thumbnail. What a page repeats many
times is data that the report's one script (``report/page.js``, beside its one style sheet
``report/style.css``) draws: each call's strip of images by number into the page's table of hashes, and a
map's markers (frontiers, graph objects, VVD candidates) from lists of numbers and names. So the report's
folder holds everything it shows, a page weighs its text, and a run of thousands of subtasks opens at once.
Nothing is fetched from elsewhere. Every string from the run
(prompts, replies, categories, ids) is HTML-escaped by the template engine's autoescaping.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import json
import math
import os
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import jinja2
import numpy as np
from markupsafe import Markup

from ..dataset import GOAL_TYPES, Dataset, DatasetError, Goal, NavMap
from ._drawing import (
    PngHref,
    floor_point,
    hundredths,
    map_frame,
    navmap_raster,
    object_marks,
    snapshot_raster,
    star_points,
    svg_coordinate,
    svg_number,
    threshold_curve,
    vvd_marks,
)
from ._failures import FAILURE_KINDS, failure_kind
from ._metrics import SUMMARY_FORMAT
from ._records import DecisionRecord, SubtaskResult, SubtaskTrace, TraceStep
from ._runfolder import REPORT_HTML, SUMMARY_JSON, RunFolder, episode_slug, write_atomic

MAX_SNAPSHOTS_SHOWN = 4
"""Explored-area snapshots drawn per subtask (evenly picked, always including the last)."""

IMAGES_SHOWN_PER_CALL = 8
"""A call's first new images are shown (a click opens one full size); the others behind a click."""

THUMBNAIL_WIDTH = 64
"""Width (px) of a call's image thumbnails, as the page draws them."""

GOAL_IMAGE_WIDTH = 160
"""Width (px) of an image goal's picture at the head of its subtask."""

THUMBNAIL_QUALITY = 40
"""WebP quality of the thumbnails (about 0.34 KB a 64 px thumbnail of the sample's frames; at 64 px it
looks as at 50, which costs 0.39 KB)."""

STEPS_SHOWN_OPEN = 4
"""A subtask's table of decision steps is shown open up to this many steps, collapsed beyond."""

EPISODE_PAGES_DIR = "episodes"
"""Folder of the per-episode pages, inside the report's folder."""

REPORT_IMAGES_DIR = "images"
"""Folder of the report's image files, inside the report's folder."""


def report_files_dir(report: Path) -> Path:
    """The folder beside a report's index that holds its episode pages and images: ``report.html`` ->
    ``report/``."""
    return report.with_suffix("")


def episode_page(report: Path, episode_id: str) -> Path:
    """The page of one episode of the report whose index is ``report``: ``report/episodes/SLUG.html``."""
    return report_files_dir(report) / EPISODE_PAGES_DIR / f"{episode_slug(episode_id)}.html"


def subtask_anchor(episode_id: str, subtask_index: int) -> str:
    """The id of a subtask's place (its row in the index, its section on its episode's page):
    ``subtask-EPISODE-INDEX`` (the episode as its file name slug), the same in every run, so other pages
    (compare) can link to it."""
    return f"subtask-{episode_slug(episode_id)}-{subtask_index}"


def format_number(
    value: Any, decimals: int = 3, *, percent: bool = False, signed: bool = False, unit: str = ""
) -> str:
    """A number for people: ``-`` for None, ``yes``/``no`` for a flag, an int as it is, a float with
    ``decimals`` decimals below 100 and rounded to a whole number from 100 on (never an exponent, never
    ``-0``), a fraction as a percentage with one decimal (``percent``), a ``+`` before a positive value
    (``signed``), and ``unit`` after a space: 3.55e-16 -> ``0.000``, 1640.4 -> ``1640``, 0.4567 with
    ``percent`` -> ``45.7%``."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and not math.isfinite(value):
        text = str(value)
    elif percent:
        text = f"{_no_negative_zero(round(100 * value, 1)):{'+' if signed else ''}.1f}%"
    elif isinstance(value, int):
        text = f"{value:+d}" if signed else str(value)
    else:
        places = decimals if abs(value) < 100 else 0
        text = f"{_no_negative_zero(round(value, places)):{'+' if signed else ''}.{places}f}"
    return f"{text} {unit}" if unit else text


def _no_negative_zero(value: float) -> float:
    return value + 0.0 if value == 0 else value


def objects_named(object_ids: Sequence[int], names: dict[int, str]) -> str:
    """A list of objects named as the prompts name them, the word said once: ``Objects 12: sofa, 3`` (3 has
    no known category), ``Object 12: sofa`` for one, ``no objects`` for none."""
    if not object_ids:
        return "no objects"
    named = [f"{i}: {names[i]}" if names.get(i) else str(i) for i in object_ids]
    return ("Object " if len(named) == 1 else "Objects ") + ", ".join(named)


def object_name(object_id: int | None, names: dict[int, str]) -> str:
    """An object as the prompts name it, with its category when known (:func:`objects_named` of one):
    ``Object 12: sofa``; ``none`` for no object."""
    return "none" if object_id is None else objects_named([object_id], names)


def number_ranges(numbers: Sequence[int]) -> str:
    """Increasing whole numbers with each run of three or more written as its ends:
    [1, 2, 3, 5, 7, 8] -> ``1-3, 5, 7, 8``."""
    runs: list[list[int]] = []
    for number in numbers:
        if runs and number == runs[-1][-1] + 1:
            runs[-1].append(number)
        else:
            runs.append([number])
    return ", ".join(f"{run[0]}-{run[-1]}" if len(run) >= 3 else ", ".join(map(str, run)) for run in runs)


def call_answer(call: DecisionRecord, names: dict[int, str]) -> str:
    """What a VLM call decided, in words: objects by name (``Object 12: sofa``, a list as ``Objects 12:
    sofa, 3: chair``), ``Frontier 3``, ``yes`` or ``no``, ``continue exploring``, a new category seen in
    ``Image 2``; ``invalid answer`` before what the fallback decided when the reply could not be parsed."""
    decision = call.decision
    if isinstance(decision, bool):
        said = "yes" if decision else "no"
    elif isinstance(decision, int):
        said = f"Frontier {decision}" if "frontier" in call.template else str(decision)
    elif isinstance(decision, list) and all(isinstance(d, int) for d in decision):
        said = objects_named(decision, names)
    elif isinstance(decision, dict) and "kind" in decision:
        kind = decision["kind"]
        if kind == "object":
            said = object_name(decision.get("object_id"), names)
        elif kind == "image":
            said = f'new category "{decision.get("category")}" in Image {decision.get("image_index")}'
        else:
            said = "continue exploring"
    elif decision is None:
        said = "no decision"
    else:
        said = json.dumps(decision, sort_keys=True, ensure_ascii=False)
    return said if call.valid else f"invalid answer; fallback: {said}"


def frontier_name(step: TraceStep, index: int) -> str:
    """A frontier of a step as the VLM saw it: ``Frontier 4``, the number its prompt gave it ("Image 4:
    Frontier 4"), or ``frontier not shown to the VLM`` (``frontier`` in runs recorded before the numbers were
    kept)."""
    if not step.frontier_images:
        return "frontier"
    number = step.frontier_images[index]
    return "frontier not shown to the VLM" if number is None else f"Frontier {number}"


def steps_phrase(steps: Sequence[int]) -> str:
    """``step 3``, or ``steps 0, 4-6`` (:func:`number_ranges`)."""
    return f"step {steps[0]}" if len(steps) == 1 else f"steps {number_ranges(steps)}"


@dataclass(frozen=True)
class FrontierMark:
    """One place on a subtask's map where frontiers were offered."""

    x: float
    z: float
    chosen: bool
    """Some step chose the frontier here."""
    title: str
    """Each name it had with the steps that gave it, then the steps that chose it: ``Frontier 2 at steps 0,
    4-6; Frontier 3 at step 1; chosen at step 1``."""

    @property
    def data(self) -> list:
        """The mark as the page's script draws it: ``[x, z, chosen (1 or 0), title]``."""
        return [hundredths(self.x), hundredths(self.z), int(self.chosen), self.title]


def frontier_marks(steps: Sequence[TraceStep]) -> list[FrontierMark]:
    """The frontiers of a subtask's steps, one mark per place (to the centimetre, in the order first
    offered): a frontier offered again at later steps is drawn once, its title naming it as each step did
    (:func:`frontier_name`), filled when any step chose it."""
    places: dict[tuple[int, int], tuple[float, float, dict[str, list[int]], list[int]]] = {}
    for step in steps:
        for index, frontier in enumerate(step.frontiers):
            place = (round(frontier[0] * 100), round(frontier[2] * 100))
            _, _, names, chosen_at = places.setdefault(place, (frontier[0], frontier[2], {}, []))
            names.setdefault(frontier_name(step, index), []).append(step.step)
            if index == step.chosen_frontier:
                chosen_at.append(step.step)
    marks = []
    for x, z, names, chosen_at in places.values():
        said = [f"{name} at {steps_phrase(offered)}" for name, offered in names.items()]
        said += [f"chosen at {steps_phrase(chosen_at)}"] if chosen_at else []
        marks.append(FrontierMark(x, z, bool(chosen_at), "; ".join(said)))
    return marks


def frontier_summary(step: TraceStep) -> str:
    """The frontiers of a step for the report's table: ``7 offered, chose Frontier 3`` in the numbering
    of the prompt, which the VLM's answer uses too."""
    if not step.frontiers:
        return "none"
    offered = f"{len(step.frontiers)} offered"
    if step.chosen_frontier is None:
        return offered
    if not step.frontier_images:
        return f"{offered}, took one"
    image = step.frontier_images[step.chosen_frontier]
    return f"{offered}, {'took one not shown to the VLM' if image is None else f'chose Frontier {image}'}"


# ---------------------------------------------------------------- image files


def thumbnail_webp(data: bytes, width: int) -> bytes | None:
    """An encoded image scaled down to ``width`` pixels (kept as it is when narrower), as WebP at
    THUMBNAIL_QUALITY; None when it cannot be decoded."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return None
    if image.shape[1] > width:
        height = max(1, round(image.shape[0] * width / image.shape[1]))
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".webp", image, [cv2.IMWRITE_WEBP_QUALITY, THUMBNAIL_QUALITY])
    return encoded.tobytes() if ok else None


@dataclass(frozen=True)
class Picture:
    """An image on a page: the address of the file shown (scaled by the page) and of the full image."""

    src: str
    full: str


class ImageFiles:
    """A page set's images, each written once into ``folder`` as ``HASH.EXT`` (HASH: the first 24 hex
    digits of the file's SHA-256, unless a name is given), and referred to from the pages as
    ``href_prefix + HASH.EXT``."""

    def __init__(self, folder: Path, href_prefix: str):
        self.folder = folder
        self.href_prefix = href_prefix
        self._thumbnails: dict[tuple[Path, int], str | None] = {}

    def add(self, data: bytes, extension: str, name: str | None = None) -> str:
        """Store ``data`` as ``NAME.EXT`` (default: named by its content) unless that file is there, and
        return its address."""
        name = f"{name or hashlib.sha256(data).hexdigest()[:24]}.{extension}"
        path = self.folder / name
        if not path.is_file():
            write_atomic(path, data)
        return self.href_prefix + name

    def png(self, data: bytes) -> str:
        """Store a PNG (the drawings' rasters) and return its address."""
        return self.add(data, "png")

    def thumbnail(self, source: Path, width: int, name: str | None = None) -> str | None:
        """The address of ``source`` scaled to ``width`` (once per source and width), its file named
        ``NAME.webp`` (default: by its content); None when it is missing or unreadable."""
        key = (source, width)
        if key not in self._thumbnails:
            small = thumbnail_webp(source.read_bytes(), width) if source.is_file() else None
            self._thumbnails[key] = None if small is None else self.add(small, "webp", name)
        return self._thumbnails[key]


def _relative_href(path: Path, page_dir: Path) -> str:
    return urllib.parse.quote(Path(os.path.relpath(path.resolve(), page_dir.resolve())).as_posix())


# ---------------------------------------------------------------- what a subtask's section shows


@dataclass(frozen=True)
class GoalView:
    """The goal as the agent got it."""

    type: str
    """object, description or image."""
    category: str
    """The target's category (for description and image goals ground truth, not given to the agent)."""
    text: str | None
    """A description goal's text."""
    image: Picture | None
    """An image goal's picture."""
    note: str | None
    """What could not be shown and why (the dataset unreadable)."""


@dataclass(frozen=True)
class CallView:
    """One VLM call: the record (its images, "Image N" being ``record.image_hashes[N - 1]``), its answer in
    words and its line in ``decisions.jsonl`` (which holds its prompt)."""

    record: DecisionRecord
    answer: str
    line: int
    new: list[int] = field(default_factory=list)
    """Numbers N of the images not shown by an earlier call of the subtask (all, for a call on its own)."""

    @property
    def shown(self) -> list[tuple[int, str]]:
        """The first IMAGES_SHOWN_PER_CALL new images, (N, hash), drawn as thumbnails."""
        return [(n, self.record.image_hashes[n - 1]) for n in self.new[:IMAGES_SHOWN_PER_CALL]]

    @property
    def linked(self) -> list[tuple[int, str]]:
        """The other new images, (N, hash), given as links."""
        return [(n, self.record.image_hashes[n - 1]) for n in self.new[IMAGES_SHOWN_PER_CALL:]]

    @property
    def seen(self) -> list[int]:
        """Numbers N of the images an earlier call of the subtask showed already."""
        return [n for n in range(1, len(self.record.image_hashes) + 1) if n not in self.new]


@dataclass(frozen=True)
class SubtaskView:
    """What the page needs for one subtask."""

    anchor: str
    result: SubtaskResult
    failure: str | None
    """The failure kind (``wrong_choice``, ``not_detected``, ...: :func:`failure_kind`); None for a
    success."""
    goal: GoalView
    chosen: str
    """The chosen object by name and id, ``Object 12: sofa``, or ``none``."""
    targets: str
    """The target instances, ``#47 (sofa)``."""
    trace: SubtaskTrace | None
    calls: list[CallView]
    map_svg: Markup
    snapshot_svgs: list[tuple[int, Markup]]

    def calls_at(self, step: int) -> list[CallView]:
        """The VLM calls of one decision step, in call order."""
        return [c for c in self.calls if c.record.step == step]


def subtask_view(
    result: SubtaskResult,
    trace: SubtaskTrace | None,
    decisions: Sequence[tuple[int, DecisionRecord]],
    goal: Goal | None,
    pictures: PagePictures,
    navmap: NavMap | None,
    navmap_ref: str | None,
    goal_note: str | None,
) -> SubtaskView:
    """Everything one subtask's section shows, its images stored as files; ``decisions`` are its calls with
    their lines in ``decisions.jsonl``."""
    names = {o.object_id: o.category for o in trace.objects} if trace else {}
    if result.chosen_object_id is not None and result.chosen_category:
        names.setdefault(result.chosen_object_id, result.chosen_category)
    calls, shown = [], set()
    for line, d in decisions:
        new = [n for n, h in enumerate(d.image_hashes, start=1) if h not in shown]
        shown.update(d.image_hashes)
        calls.append(CallView(d, call_answer(d, names), line, new))
    href_of = pictures.files.png
    return SubtaskView(
        anchor=subtask_anchor(*result.key),
        result=result,
        failure=failure_kind(result),
        goal=_goal_view(result, goal, calls, pictures, goal_note),
        chosen=object_name(result.chosen_object_id, names),
        targets=", ".join(f"#{t} ({result.goal_category})" for t in result.target_ids) or "none",
        trace=trace,
        calls=calls,
        map_svg=subtask_map_svg(trace, navmap, navmap_ref, href_of) if trace else Markup(""),
        snapshot_svgs=_snapshot_svgs(trace, navmap, navmap_ref, href_of) if trace else [],
    )


def _goal_view(
    result: SubtaskResult,
    goal: Goal | None,
    calls: Sequence[CallView],
    pictures: PagePictures,
    note: str | None,
) -> GoalView:
    """The goal from the dataset; an image goal's picture is its prompts' Image 1 (as the agent got it),
    else a thumbnail of the dataset's file."""
    image = None
    if result.goal_type == "image":
        if calls and calls[0].record.image_hashes:
            image = pictures.run_image(calls[0].record.image_hashes[0], GOAL_IMAGE_WIDTH)
        if image is None and goal is not None and goal.image and pictures.dataset is not None:
            path = pictures.dataset.goal_image_path(goal)
            src = pictures.files.thumbnail(path, GOAL_IMAGE_WIDTH)
            image = Picture(src, _relative_href(path, pictures.page_dir)) if src else None
    text = goal.text if goal is not None and result.goal_type == "description" else None
    missing = (result.goal_type == "description" and text is None) or (
        result.goal_type == "image" and image is None
    )
    return GoalView(
        type=result.goal_type,
        category=result.goal_category,
        text=text,
        image=image,
        note=(note or "not recorded in the run") if missing else None,
    )


@dataclass
class PagePictures:
    """Where a page's pictures come from (the run's images, the dataset's goal images) and go to."""

    run: RunFolder
    files: ImageFiles
    page_dir: Path
    dataset: Dataset | None

    def run_image(self, sha256: str, width: int = THUMBNAIL_WIDTH) -> Picture | None:
        """A stored image of the run (the run writes each once, named by its hash): its thumbnail ``width``
        px wide (at THUMBNAIL_WIDTH named by the hash too), linked to the image itself; None when it is not
        stored (or cannot be decoded)."""
        path = self.run.image_path(sha256)
        if path is None:
            return None
        src = self.files.thumbnail(path, width, sha256 if width == THUMBNAIL_WIDTH else None)
        return Picture(src, _relative_href(path, self.page_dir)) if src else None

    def image_addresses(self) -> dict[str, str]:
        """How a page's script finds a run image of hash H: ``thumbnail`` and ``full`` with ``{}`` for H (the
        thumbnails :meth:`run_image` writes, the run's own files)."""
        return {
            "thumbnail": self.files.href_prefix + "{}.webp",
            "full": _relative_href(self.run.images_dir, self.page_dir) + "/{}.jpg",
        }


# ---------------------------------------------------------------- the pages


def write_report(
    run_dir: str | Path,
    *,
    out: str | Path | None = None,
    dataset_path: str | Path | None = None,
    max_subtasks: int | None = None,
) -> Path:
    """Build the report of a run folder (``report.html``, its episode pages and images) and return the
    index's path.

    Args:
        run_dir: the run folder.
        out: where to write the index (default ``RUN_DIR/report.html``); the rest goes into the folder of
            the same name without ``.html`` beside it.
        dataset_path: the dataset for the nav maps and goals (default the manifest's ``dataset_path``);
            maps are drawn without the nav map, and goals without their text, when it cannot be read.
        max_subtasks: subtasks drawn on the episode pages, in run order (default all; all are listed in the
            index).
    """
    run = RunFolder(run_dir)
    manifest = run.read_manifest()
    results, decisions, trace_list = run.records()
    traces = {t.key: t for t in trace_list}
    summary = _summary(run)
    index = Path(out) if out else run.path / REPORT_HTML
    pages_dir = report_files_dir(index) / EPISODE_PAGES_DIR
    files = ImageFiles(report_files_dir(index) / REPORT_IMAGES_DIR, f"../{REPORT_IMAGES_DIR}/")
    dataset, dataset_note = _open_dataset(dataset_path or manifest.get("dataset_path"))
    navmaps, navmap_note = _load_navmaps(dataset, dataset_note, sorted({t.scene for t in traces.values()}))
    goals = _dataset_goals(dataset)
    calls = calls_by_subtask(decisions)

    drawn = results if max_subtasks is None else results[: max(0, max_subtasks)]
    episodes: dict[str, list[SubtaskResult]] = {}
    for result in drawn:
        episodes.setdefault(result.episode_id, []).append(result)
    environment = html_environment()
    pictures = PagePictures(run, files, pages_dir, dataset)
    page_of: dict[tuple[str, int], str] = {}
    for episode_id, episode_results in episodes.items():
        page = episode_page(index, episode_id)
        scenes = sorted({traces[r.key].scene for r in episode_results if r.key in traces} & set(navmaps))
        scene_ids = {scene: f"navmap-{number}" for number, scene in enumerate(scenes)}
        views = []
        for result in episode_results:
            trace = traces.get(result.key)
            scene = trace.scene if trace else None
            views.append(
                subtask_view(
                    result,
                    trace,
                    calls.get(result.key, []),
                    goals.get(result.key),
                    pictures,
                    navmaps.get(scene) if scene else None,
                    scene_ids.get(scene) if scene else None,
                    dataset_note,
                )
            )
            page_of[result.key] = _relative_href(page, index.parent) + "#" + subtask_anchor(*result.key)
        html = environment.get_template("episode.html.j2").render(
            title=f"{episode_id} · msgnav-replay run {run.path.name}",
            episode_id=episode_id,
            index_href=_relative_href(index, page.parent),
            navmap_defs=navmap_defs({s: navmaps[s] for s in scenes}, scene_ids, files),
            navmap_note=navmap_note,
            views=views,
            steps_open=STEPS_SHOWN_OPEN,
            image_index=(table := page_image_table(views, pictures)),
            page_images={**pictures.image_addresses(), "hashes": list(table)},
            assets_href="../",
        )
        write_atomic(page, html)
    write_page_assets(report_files_dir(index))

    html = environment.get_template("report.html.j2").render(
        title=f"msgnav-replay run {run.path.name}",
        manifest=manifest,
        rooms=manifest.get("rooms") if isinstance(manifest.get("rooms"), dict) else None,
        rooms_line=rooms_line(manifest),
        run_description=run_description(manifest),
        manifest_json=json.dumps(manifest, indent=2, sort_keys=True),
        summary=summary,
        groups=[("overall", summary["overall"])]
        + [
            (g, group) for g, group in summary["by_goal_type"].items() if g in GOAL_TYPES or group["subtasks"]
        ],
        threshold_svg=threshold_curve_svg(summary),
        results=results,
        goal_texts={key: goal.text for key, goal in goals.items() if goal.text},
        failure_of=failure_kind,
        failure_meaning=FAILURE_KINDS,
        page_of=page_of,
        anchor=subtask_anchor,
        hidden=len(results) - len(drawn),
        navmap_note=navmap_note,
        assets_href=urllib.parse.quote(report_files_dir(index).name) + "/",
    )
    write_atomic(index, html)
    return index


PAGE_ASSETS = ("style.css", "page.js")
"""The files every page of a report links (``eval/templates``), written once into the report's folder."""


def write_page_assets(folder: Path) -> None:
    """Write :data:`PAGE_ASSETS` into a report's folder, as the package holds them."""
    templates = importlib.resources.files("msgnav_replay.eval") / "templates"
    for name in PAGE_ASSETS:
        write_atomic(folder / name, (templates / name).read_bytes())


# ---------------------------------------------------------------- inputs


def calls_by_subtask(
    decisions: Sequence[DecisionRecord],
) -> dict[tuple[str, int], list[tuple[int, DecisionRecord]]]:
    """A run's calls (in run order, as ``decisions.jsonl`` lists them) by subtask, each with its line in
    ``decisions.jsonl`` (from 1)."""
    calls: dict[tuple[str, int], list[tuple[int, DecisionRecord]]] = {}
    for line, decision in enumerate(decisions, start=1):
        calls.setdefault((decision.episode_id, decision.subtask_index), []).append((line, decision))
    return calls


def _summary(run: RunFolder) -> dict:
    """summary.json when present in today's layout, else computed from the records (at the success distance
    of an older summary.json, else the run's)."""
    if not (run.path / SUMMARY_JSON).is_file():
        return run.score()[2]
    summary = run.read_summary()
    if summary.get("format") == SUMMARY_FORMAT:
        return summary
    return run.score(success_distance=summary.get("success_distance"))[2]


def _open_dataset(dataset_path: str | Path | None) -> tuple[Dataset | None, str | None]:
    """The dataset of the nav maps and goals, or None and why not."""
    if not dataset_path:
        return None, "the manifest names no dataset_path"
    try:
        return Dataset(dataset_path), None
    except (DatasetError, OSError, ValueError) as error:
        return None, str(error)


def _load_navmaps(
    dataset: Dataset | None, dataset_note: str | None, scenes: Sequence[str]
) -> tuple[dict[str, NavMap], str | None]:
    """Nav maps of the scenes, and a note when some could not be read (the maps are then drawn without)."""
    if not scenes:
        return {}, None
    if dataset is None:
        return {}, f"nav map unavailable ({dataset_note}): drawn without it"
    navmaps, problems = {}, []
    for scene in scenes:
        try:
            navmaps[scene] = dataset.scene(scene).navmap
        except (DatasetError, OSError, ValueError) as error:
            problems.append(str(error))
    note = f"nav map unavailable ({'; '.join(problems)}): drawn without it" if problems else None
    return navmaps, note


def _dataset_goals(dataset: Dataset | None) -> dict[tuple[str, int], Goal]:
    """Every subtask's goal in the dataset, by (episode id, subtask index); none when it cannot be read."""
    if dataset is None:
        return {}
    try:
        episodes = dataset.episodes
    except (DatasetError, OSError, ValueError):
        return {}
    return {(e.episode_id, i): s.goal for e in episodes for i, s in enumerate(e.subtasks)}


# ---------------------------------------------------------------- drawings (templates/maps.svg.j2)


def _maps():
    """The drawing macros."""
    return html_environment().get_template("maps.svg.j2").module


def page_image_table(views: Sequence[SubtaskView], pictures: PagePictures) -> dict[str, int]:
    """The run images a page's calls show (each call's new images), each once by hash, numbered in order
    of first use: the page lists the hashes once and each call's strip names its images by number (the
    page's script draws them), so an image costs a page its hash once, not its addresses at every call.
    An image drawn by any call of the page gets its thumbnail (one only linked gets none); one that is not
    stored, or drawn and undecodable, is left out (its strips show "not stored")."""
    calls = [call for view in views for call in view.calls]
    drawn = {sha for call in calls for _, sha in call.shown}
    shown = dict.fromkeys(sha for call in calls for _, sha in call.shown + call.linked)
    usable = [
        sha
        for sha in shown
        if pictures.run.image_path(sha) is not None
        and (sha not in drawn or pictures.run_image(sha) is not None)
    ]
    return {sha: number for number, sha in enumerate(usable)}


def navmap_defs(navmaps: dict[str, NavMap], scene_ids: dict[str, str], files: ImageFiles) -> Markup:
    """One hidden SVG holding each scene's nav map image once; maps reference it with ``<use>``."""
    return _maps().navmap_defs([navmap_raster(navmaps[s], scene_ids[s], files.png) for s in sorted(navmaps)])


def subtask_map_svg(
    trace: SubtaskTrace,
    navmap: NavMap | None,
    navmap_ref: str | None,
    href_of: PngHref,
    width_px: int = 460,
) -> Markup:
    """The top-down map of one subtask (x to the right, z down, as the nav map's rows and columns)."""
    explored = snapshot_raster(trace.explored[-1], href_of) if trace.explored else None
    return _maps().subtask_map(trace, map_frame(trace, navmap, width_px), navmap_ref, explored)


def _snapshot_svgs(
    trace: SubtaskTrace, navmap: NavMap | None, navmap_ref: str | None, href_of: PngHref, width_px: int = 150
) -> list[tuple[int, Markup]]:
    """Small maps of the explored area growing: up to MAX_SNAPSHOTS_SHOWN snapshots, the last included."""
    if len(trace.explored) < 2:
        return []
    picks = np.unique(np.linspace(0, len(trace.explored) - 1, MAX_SNAPSHOTS_SHOWN).round().astype(int))
    frame = map_frame(trace, navmap, width_px)
    positions = {s.step: s.position for s in trace.steps}
    maps = _maps()
    drawn = []
    for index in picks.tolist():
        snapshot = trace.explored[index]
        svg = maps.snapshot_map(
            frame, navmap_ref, snapshot_raster(snapshot, href_of), snapshot.step, positions.get(snapshot.step)
        )
        drawn.append((snapshot.step, svg))
    return drawn


def threshold_curve_svg(summary: dict, width_px: int = 520, height_px: int = 260) -> Markup:
    """SR (%) against the success threshold (m), overall and per goal type (paper Table 5)."""
    return _maps().threshold_curve(threshold_curve(summary, width_px, height_px))


@functools.cache
def html_environment() -> jinja2.Environment:
    """The Jinja environment of the HTML pages and drawings (``eval/templates``), autoescaping every value
    always (one per process: templates compile once)."""
    environment = jinja2.Environment(
        loader=jinja2.PackageLoader("msgnav_replay.eval", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    environment.policies["json.dumps_kwargs"] = {"sort_keys": True, "separators": (",", ":")}
    environment.filters["tojson_pretty"] = lambda value: json.dumps(
        value, indent=2, sort_keys=True, ensure_ascii=False
    )
    environment.filters["num"] = svg_number
    environment.filters["cm"] = svg_coordinate
    environment.filters["fmt"] = format_number
    environment.filters["xz"] = floor_point
    environment.globals.update(
        star_points=star_points,
        object_marks=object_marks,
        vvd_marks=vvd_marks,
        frontier_marks=frontier_marks,
        frontier_summary=frontier_summary,
        number_ranges=number_ranges,
        images_shown=IMAGES_SHOWN_PER_CALL,
        failure_meaning=FAILURE_KINDS,
    )
    return environment


ROOM_SOURCE_WORDS = {
    "observed": "recognised per frame from its detections",
    "ground-truth": "the dataset's",
    "none": "none in the graph or prompts",
}


def rooms_line(manifest: dict[str, Any]) -> str | None:
    """Where the run's rooms came from, from the manifest's ``rooms`` (None for a manifest without it):
    ``rooms: SOURCE (what it means; set in the config | the default for MODEL)`` and its warning, if any."""
    rooms = manifest.get("rooms")
    if not isinstance(rooms, dict):
        return None
    source = rooms.get("source")
    how = "set in the config" if rooms.get("explicit") else f"the default for {manifest.get('model', '?')}"
    line = f"rooms: {source} ({ROOM_SOURCE_WORDS.get(source, '?')}; {how})"
    return f"{line}. WARNING: {rooms['warning']}" if rooms.get("warning") else line


PERCEPTION_WORDS = {"gt": "detection upper bound"}
"""What a perception plugin's figures are, where they are not a detector's (``gt``: the dataset's instance
masks, so every figure is an upper bound on detection)."""


def run_description(manifest: dict[str, Any]) -> str:
    """What a run's SR is, from its manifest: ``MODE · perception PLUGIN (what it means) · protocol NAME ·
    success RULE`` (``route · perception gt (detection upper bound) · protocol default · success stop``); a
    field the manifest lacks (a run made before it was recorded) reads ``?``, the rule ``stop``."""
    config = manifest.get("config") if isinstance(manifest.get("config"), dict) else {}
    perception = config.get("perception") if isinstance(config.get("perception"), dict) else {}
    plugin = perception.get("plugin", "?")
    meaning = f" ({PERCEPTION_WORDS[plugin]})" if plugin in PERCEPTION_WORDS else ""
    return (
        f"{manifest.get('mode', '?')} · perception {plugin}{meaning} · "
        f"protocol {manifest.get('protocol', '?')} · success {manifest.get('success_rule', 'stop')}"
    )


def format_summary(summary: dict[str, Any]) -> str:
    """A summary as plain text for a terminal: SR / SPL overall and per goal type, the sweep, VLM totals.
    Rates are fractions with 3 decimals, as ``eval`` prints them."""

    def fraction(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    lines = [
        f"success distance {summary['success_distance']} m, rule {summary.get('success_rule', 'stop')}",
        f"{'':<14}{'subtasks':>9}{'SR':>9}{'SPL':>9}",
    ]
    groups = [("overall", summary["overall"]), *summary["by_goal_type"].items()]
    for name, group in groups:
        lines.append(f"{name:<14}{group['subtasks']:>9}{fraction(group['sr']):>9}{fraction(group['spl']):>9}")
    if "sr_any_stop" in summary["overall"]:
        lines.append(
            "SR by rule: "
            + "  ".join(
                f"{name} stop {fraction(group['sr_stop'])} any-stop {fraction(group['sr_any_stop'])}"
                for name, group in groups
            )
            + " (any-stop: the distance where the subtask ended, STOP or not)"
        )
    lines.append(
        "SR at threshold: " + "  ".join(f"{k} m {fraction(v)}" for k, v in summary["sr_at_threshold"].items())
    )
    vlm, kss = summary["vlm"], summary["kss"]
    per_prompt = "-" if vlm["images_per_prompt"] is None else f"{vlm['images_per_prompt']:.2f}"
    lines.append(
        f"VLM: {vlm['calls']} calls, {vlm['requests']} requests, {vlm['cache_hits']} cache hits, "
        f"{vlm['tokens_in']} tokens in, {vlm['tokens_out']} out, {per_prompt} images/prompt, "
        f"{vlm['invalid_answers']} invalid answers, {vlm['fallbacks']} fallbacks, ${vlm['cost_usd']:.4f}"
    )
    per_query = "-" if kss["key_images_per_query"] is None else f"{kss['key_images_per_query']:.2f}"
    capped = "-" if kss["capped_queries"] is None else kss["capped_queries"]
    lines.append(
        f"KSS: {per_query} key images per find_target query over {kss['find_target_queries']} queries, "
        f"{capped} cut by the image cap"
    )
    regret = summary["frontier_regret_m"]
    if regret["mean"] is not None:
        lines.append(f"frontier regret: {regret['mean']:.3f} m mean over {regret['choices']} choices")
    lines.append("end reasons: " + ", ".join(f"{k} {v}" for k, v in summary["end_reasons"].items()))
    failures = ", ".join(f"{k} {v}" for k, v in summary.get("failures", {}).items() if v)
    lines.append("failures: " + (failures or "none"))
    lines.append("failed episodes: " + (", ".join(summary["failed_episodes"]) or "none"))
    return "\n".join(lines)
