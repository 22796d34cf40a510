"""``report.html``: one self-contained page per run, readable offline (DESIGN.md section 6).

The page holds the summary and the per-goal-type table, the SR-versus-threshold
curve (paper Table 5, inline SVG), a table of every subtask, and for each of the
first ``max_subtasks`` subtasks a top-down map in the style of the paper's VVD
figure (nav map, explored area, path, graph objects, frontiers offered and chosen,
the chosen target, ground-truth viewpoints, VVD candidates coloured by visibility
score), the key images the VLM saw and what it answered.

Nothing is fetched: CSS is inline, maps are inline SVG, images are base64 JPEG/PNG
thumbnails, each embedded once (a CSS class per image, a shared SVG ``<image>``
per scene nav map). Every string from the run (prompts, replies, categories, ids)
is HTML-escaped by the template engine's autoescaping.
"""

from __future__ import annotations

import base64
import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import jinja2
import numpy as np
from markupsafe import Markup

from ..dataset import GOAL_TYPES, Dataset, DatasetError, NavMap
from ._drawing import (
    floor_point,
    lowest_score_first,
    map_frame,
    navmap_raster,
    score_color,
    snapshot_raster,
    star_points,
    svg_number,
    threshold_curve,
)
from ._metrics import SUMMARY_FORMAT
from ._records import DecisionRecord, SubtaskResult, SubtaskTrace, TraceStep
from ._runfolder import REPORT_HTML, SUMMARY_JSON, RunFolder, episode_slug, write_atomic

PROMPT_CHARS_SHOWN = 4000
"""Prompt texts longer than this are cut in the report (decisions.jsonl keeps them whole)."""

MAX_SNAPSHOTS_SHOWN = 4
"""Explored-area snapshots drawn per subtask (evenly picked, always including the last)."""


@dataclass(frozen=True)
class _SubtaskView:
    """What the template needs for one subtask."""

    anchor: str
    result: SubtaskResult
    trace: SubtaskTrace | None
    decisions: list[DecisionRecord]
    map_svg: Markup
    snapshot_svgs: list[tuple[int, Markup]]

    def calls_at(self, step: int) -> list[DecisionRecord]:
        """The VLM calls of one decision step, in call order."""
        return [d for d in self.decisions if d.step == step]


def subtask_anchor(episode_id: str, subtask_index: int) -> str:
    """The id of a subtask's place in ``report.html``: ``subtask-EPISODE-INDEX`` (the episode as its file
    name slug), the same in every run, so other pages (compare) can link to it."""
    return f"subtask-{episode_slug(episode_id)}-{subtask_index}"


def frontier_title(step: TraceStep, index: int) -> str:
    """A frontier of a step as the VLM saw it: ``step 3: Frontier 4 (chosen)``, the number its prompt gave
    it ("Image 4: Frontier 4"), or ``step 3: frontier not shown to the VLM`` (without a number in runs
    recorded before the numbers were kept)."""
    if not step.frontier_images:
        name = "frontier"
    elif step.frontier_images[index] is None:
        name = "frontier not shown to the VLM"
    else:
        name = f"Frontier {step.frontier_images[index]}"
    return f"step {step.step}: {name}{' (chosen)' if index == step.chosen_frontier else ''}"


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


def write_report(
    run_dir: str | Path,
    *,
    out: str | Path | None = None,
    dataset_path: str | Path | None = None,
    max_subtasks: int = 200,
    thumbnail_width: int = 160,
) -> Path:
    """Build ``report.html`` for a run folder and return its path.

    Args:
        run_dir: the run folder.
        out: where to write (default ``RUN_DIR/report.html``).
        dataset_path: the dataset for the nav maps (default the manifest's ``dataset_path``); maps are drawn
            without the nav map when it cannot be read.
        max_subtasks: subtasks drawn in detail (all are listed in the table).
        thumbnail_width: width in pixels of the key-image thumbnails.
    """
    run = RunFolder(run_dir)
    manifest = run.read_manifest()
    results, decisions, trace_list = run.records()
    traces = {t.key: t for t in trace_list}
    summary = _summary(run)
    navmaps, navmap_note = _load_navmaps(
        dataset_path or manifest.get("dataset_path"), sorted({t.scene for t in traces.values()})
    )
    calls: dict[tuple[str, int], list[DecisionRecord]] = {}
    for decision in decisions:
        calls.setdefault((decision.episode_id, decision.subtask_index), []).append(decision)

    shown = results[: max(0, max_subtasks)]
    scene_ids = {scene: f"navmap-{index}" for index, scene in enumerate(sorted(navmaps))}
    views = []
    for result in shown:
        trace = traces.get(result.key)
        navmap = navmaps.get(trace.scene) if trace else None
        navmap_ref = scene_ids.get(trace.scene) if trace else None
        views.append(
            _SubtaskView(
                anchor=subtask_anchor(*result.key),
                result=result,
                trace=trace,
                decisions=calls.get(result.key, []),
                map_svg=subtask_map_svg(trace, navmap, navmap_ref) if trace else Markup(""),
                snapshot_svgs=_snapshot_svgs(trace, navmap, navmap_ref) if trace else [],
            )
        )
    hashes = sorted({h for v in views for h in _view_hashes(v)})
    thumbnails = {h: _thumbnail(run, h, thumbnail_width) for h in hashes}
    html = (
        html_environment()
        .get_template("report.html.j2")
        .render(
            title=f"msgnav-replay run {run.path.name}",
            manifest=manifest,
            rooms=manifest.get("rooms") if isinstance(manifest.get("rooms"), dict) else None,
            rooms_line=rooms_line(manifest),
            run_description=run_description(manifest),
            manifest_json=json.dumps(manifest, indent=2, sort_keys=True),
            summary=summary,
            goal_types=[
                g
                for g in summary["by_goal_type"]
                if g in GOAL_TYPES or summary["by_goal_type"][g]["subtasks"]
            ],
            threshold_svg=threshold_curve_svg(summary),
            results=results,
            drawn={v.result.key for v in views},
            anchor=subtask_anchor,
            frontier_summary=frontier_summary,
            views=views,
            hidden=len(results) - len(shown),
            navmap_defs=_navmap_defs(navmaps, scene_ids),
            navmap_note=navmap_note,
            thumbnail_css=Markup("\n".join(_thumbnail_css(h, t) for h, t in thumbnails.items())),
            thumbnail_class={h: _thumbnail_class(h) for h in hashes},
            missing_images={h for h, t in thumbnails.items() if t is None},
            prompt_chars=PROMPT_CHARS_SHOWN,
            fmt=_format_number,
        )
    )
    path = Path(out) if out else run.path / REPORT_HTML
    write_atomic(path, html)
    return path


# ---------------------------------------------------------------- inputs


def _summary(run: RunFolder) -> dict:
    """summary.json when present in today's layout, else computed from the records (at the success distance
    of an older summary.json, else the run's)."""
    if not (run.path / SUMMARY_JSON).is_file():
        return run.score()[2]
    summary = run.read_summary()
    if summary.get("format") == SUMMARY_FORMAT:
        return summary
    return run.score(success_distance=summary.get("success_distance"))[2]


def _load_navmaps(
    dataset_path: str | Path | None, scenes: Sequence[str]
) -> tuple[dict[str, NavMap], str | None]:
    """Nav maps of the scenes, and a note when some could not be read (the maps are then drawn without)."""
    if not scenes:
        return {}, None
    if not dataset_path:
        return {}, "the manifest names no dataset_path: maps are drawn without the nav map"
    navmaps, problems = {}, []
    try:
        dataset = Dataset(dataset_path)
        for scene in scenes:
            try:
                navmaps[scene] = dataset.scene(scene).navmap
            except (DatasetError, OSError, ValueError) as error:
                problems.append(str(error))
    except (DatasetError, OSError, ValueError) as error:
        problems.append(str(error))
    note = f"nav map unavailable ({'; '.join(problems)}): drawn without it" if problems else None
    return navmaps, note


def _view_hashes(view: _SubtaskView) -> list[str]:
    """The images a subtask's section shows: those of its VLM calls (its steps' key images among them)."""
    return [h for d in view.decisions for h in d.image_hashes]


def _thumbnail(run: RunFolder, sha256: str, width: int) -> tuple[int, int, str] | None:
    """(width, height, base64 JPEG) of a stored image scaled to ``width``; None if missing or unreadable."""
    path = run.image_path(sha256)
    if path is None:
        return None
    image = cv2.imdecode(np.frombuffer(path.read_bytes(), dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return None
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 75])
    return (width, height, base64.b64encode(encoded.tobytes()).decode()) if ok else None


def _thumbnail_class(sha256: str) -> str:
    return f"img-{sha256[:16]}"


def _thumbnail_css(sha256: str, thumbnail: tuple[int, int, str] | None) -> str:
    if thumbnail is None:
        return ""
    width, height, data = thumbnail
    return (
        f".{_thumbnail_class(sha256)}{{width:{width}px;height:{height}px;"
        f"background-image:url(data:image/jpeg;base64,{data})}}"
    )


# ---------------------------------------------------------------- drawings (templates/maps.svg.j2)


def _maps():
    """The drawing macros."""
    return html_environment().get_template("maps.svg.j2").module


def _navmap_defs(navmaps: dict[str, NavMap], scene_ids: dict[str, str]) -> Markup:
    """One hidden SVG holding each scene's nav map image once; maps reference it with ``<use>``."""
    return _maps().navmap_defs([navmap_raster(navmaps[s], scene_ids[s]) for s in sorted(navmaps)])


def subtask_map_svg(
    trace: SubtaskTrace, navmap: NavMap | None, navmap_ref: str | None, width_px: int = 460
) -> Markup:
    """The top-down map of one subtask (x to the right, z down, as the nav map's rows and columns)."""
    explored = snapshot_raster(trace.explored[-1]) if trace.explored else None
    return _maps().subtask_map(trace, map_frame(trace, navmap, width_px), navmap_ref, explored)


def _snapshot_svgs(
    trace: SubtaskTrace, navmap: NavMap | None, navmap_ref: str | None, width_px: int = 150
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
            frame, navmap_ref, snapshot_raster(snapshot), snapshot.step, positions.get(snapshot.step)
        )
        drawn.append((snapshot.step, svg))
    return drawn


def threshold_curve_svg(summary: dict, width_px: int = 520, height_px: int = 260) -> Markup:
    """SR (%) against the success threshold (m), overall and per goal type (paper Table 5)."""
    return _maps().threshold_curve(threshold_curve(summary, width_px, height_px))


def _format_number(value: Any, digits: int = 3, percent: bool = False) -> str:
    """Numbers for tables: '-' for None, a percentage with one decimal, or ``digits`` significant figures."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if percent:
        return f"{100 * value:.1f}%"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}g}"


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
    environment.filters["tojson_pretty"] = lambda value: json.dumps(
        value, indent=2, sort_keys=True, ensure_ascii=False
    )
    environment.filters["num"] = svg_number
    environment.filters["xz"] = floor_point
    environment.globals.update(
        score_color=score_color,
        star_points=star_points,
        lowest_score_first=lowest_score_first,
        frontier_title=frontier_title,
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
    lines.append("failed episodes: " + (", ".join(summary["failed_episodes"]) or "none"))
    return "\n".join(lines)
