"""The report: an index (report.html) and a page per episode, escaped, its images files that exist, drawn
with or without the dataset's nav map."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import urllib.parse
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from _tiny_dataset import write_tiny_dataset
from eval_fakes import make_decision, make_result, make_run, make_trace

from msgnav_replay.eval import (
    EpisodeRecord,
    RunFolder,
    TraceObject,
    TraceStep,
    VVDTrace,
    subtask_anchor,
    write_report,
)
from msgnav_replay.eval._drawing import object_marks, score_color, svg_coordinate, vvd_marks
from msgnav_replay.eval._report import (
    call_answer,
    format_number,
    frontier_marks,
    frontier_name,
    frontier_summary,
    number_ranges,
    threshold_curve_svg,
)

HOSTILE_REPLY = '<script>alert("x")</script> Object 1'


def small_run(tmp_path, **kwargs):
    episodes = {
        "s0-e0": [
            make_result("s0-e0", 0, "object", 0.1, 2.0, 4.0, goal_category="chair"),
            make_result("s0-e0", 1, "image", 0.6, 1.0, 1.0, goal_category="<b>sofa</b>"),
        ]
    }
    replies = {("s0-e0", 0): [(HOSTILE_REPLY, {"object": 1}), ("Yes", {"verified": True})]}
    return make_run(tmp_path / "run", episodes=episodes, replies=replies, **kwargs)


def fake_dataset(root):
    (root / "scenes" / "s0").mkdir(parents=True)
    (root / "dataset.json").write_text(
        json.dumps(
            {
                "format": "msgnav-replay",
                "version": 1,
                "name": "tiny",
                "success_distance": 0.25,
                "scenes": ["s0"],
            }
        )
    )
    navigable = np.zeros((40, 50), dtype=bool)
    navigable[2:38, 2:48] = True
    np.savez(
        root / "scenes" / "s0" / "navmap.npz",
        navigable=navigable,
        origin=np.array([-0.5, -0.5]),
        resolution=np.float64(0.1),
        floor_y=np.float64(0.0),
    )
    return root


def episode_html(run, episode_id: str = "s0-e0") -> str:
    return (run.path / "report" / "episodes" / f"{episode_id}.html").read_text()


def local_references(page: Path) -> list[Path]:
    """The files a page's src and href attributes name (links within a page left out), and those its
    script draws the calls' images from (:func:`strip_files`)."""
    targets = re.findall(r'(?:src|href)="([^"#][^"]*)"', page.read_text())
    return [page.parent / urllib.parse.unquote(t.split("#")[0]) for t in targets] + strip_files(page)


def strip_items(page: Path) -> list[tuple[str, str | None, bool]]:
    """What an episode page's script draws, read as it reads it: for each item of each call's strip
    (``data-images`` drawn as thumbnails, ``data-more`` as links), (Image number, run image hash or None
    for "not stored", drawn)."""
    html = page.read_text()
    table = re.search(r'<script type="application/json" id="page-images">(.*?)</script>', html)
    hashes = json.loads(table.group(1))["hashes"] if table else []
    items = []
    for attribute, data in re.findall(r'data-(images|more)="([^"]*)"', html):
        for item in data.split():
            number, entry = item.split(":")
            items.append((number, None if entry == "-" else hashes[int(entry)], attribute == "images"))
    return items


def strip_files(page: Path) -> list[Path]:
    """The files behind an episode page's strips: each item's full image, and a drawn one's thumbnail,
    at the addresses the page's table gives (``{}`` standing for the hash)."""
    table = re.search(r'<script type="application/json" id="page-images">(.*?)</script>', page.read_text())
    if not table:
        return []
    addresses = json.loads(table.group(1))
    files = []
    for _, sha, drawn in strip_items(page):
        if sha is not None:
            kinds = ("full", "thumbnail") if drawn else ("full",)
            files += [page.parent / urllib.parse.unquote(addresses[k].replace("{}", sha)) for k in kinds]
    return files


def test_report_is_offline_escapes_everything_and_references_only_files_that_exist(tmp_path):
    run = small_run(tmp_path)
    run.finalize()
    index = write_report(run.path)
    pages = [index, *sorted((run.path / "report" / "episodes").glob("*.html"))]
    html = {page.name: page.read_text() for page in pages}
    episode = html["s0-e0.html"]
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; Object 1" in episode
    assert all('<script>alert("x")' not in text for text in html.values())
    assert "&lt;b&gt;sofa&lt;/b&gt;" in html["report.html"] and "<b>sofa</b>" not in html["report.html"]
    # the scripts are the report's own: the index's table inline, an episode's image table inline and the
    # script that draws from it a file of the report's folder, as is the style sheet every page links; no
    # resource from elsewhere, no inlined image
    assert html["report.html"].count("<script") == 1 and "<script>" in html["report.html"]
    assert '<link rel="stylesheet" href="report/style.css">' in html["report.html"]
    assert episode.count("<script") == 2 and '<script type="application/json" id="page-images">' in episode
    assert '<script src="../page.js"></script>' in episode and 'href="../style.css"' in episode
    for text in html.values():
        assert not re.search(r"https?://|@import|data:image", text)
    # every image and link is a file that exists: the run's two stored images (and their thumbnails in
    # the report's folder), the maps' PNGs
    references = [target for page in pages for target in local_references(page)]
    assert references and all(target.is_file() for target in references)
    shown = {t.resolve() for t in references if t.suffix == ".jpg"}
    assert shown == {p.resolve() for p in (run.path / "images").glob("*.jpg")} and len(shown) == 2
    thumbnails = {t.resolve() for t in references if t.suffix == ".webp" and len(t.stem) == 64}
    assert thumbnails == {(run.path / "report" / "images" / f"{t.stem}.webp").resolve() for t in shown}
    # the per-subtask maps, the threshold curve and the note about the missing nav map
    assert episode.count('class="map"') >= 2 and 'class="curve"' in html["report.html"]
    assert "manifest names no dataset_path" in episode
    assert 'id="navmap-0"' not in episode


def test_report_draws_the_nav_map_once_per_episode_page(tmp_path):
    dataset = fake_dataset(tmp_path / "dataset")
    run = small_run(tmp_path, dataset_path=str(dataset))
    run.finalize()
    write_report(run.path)
    html = episode_html(run)
    assert html.count('id="navmap-0"') == 1
    assert html.count('<use href="#navmap-0"/>') >= 2  # both subtasks' maps (and the snapshot strips)
    assert "nav map unavailable" not in html
    assert len(list((run.path / "report" / "images").glob("*.png"))) >= 2  # nav map, explored grids


def test_report_notes_an_unreadable_dataset_and_still_draws(tmp_path):
    run = small_run(tmp_path, dataset_path=str(tmp_path / "nowhere"))
    index = write_report(run.path).read_text()  # no summary.json yet: computed from the episodes
    assert "nav map unavailable" in index and "dataset folder not found" in index
    assert episode_html(run).count('class="map"') >= 2


def test_report_caps_the_subtasks_drawn(tmp_path):
    run = make_run(
        tmp_path / "run",
        episodes={f"e{i}": [make_result(f"e{i}", 0, "object", 0.1, 1.0, 1.0)] for i in range(5)},
    )
    index = write_report(run.path, max_subtasks=2, out=tmp_path / "r.html").read_text()
    pages = sorted((tmp_path / "r" / "episodes").glob("*.html"))
    assert [p.name for p in pages] == ["e0.html", "e1.html"]
    assert sum(p.read_text().count('<section class="subtask"') for p in pages) == 2
    assert "3 subtasks are listed but not drawn" in index
    assert index.count("<tr id=") == 5


def test_vvd_candidates_are_coloured_by_score():
    assert score_color(0.0) == "#440154"  # viridis' dark end
    assert score_color(1.0) == "#fde725"  # its bright end
    assert score_color(0.97) != score_color(0.05)


def test_threshold_curve_places_points_by_rate():
    summary = {"sr_at_threshold": {"0.25": 0.0, "1.0": 1.0}, "by_goal_type": {}, "success_distance": 0.25}
    svg = str(threshold_curve_svg(summary, width_px=520, height_px=260))
    # plot box: x from 48 to 520 - 110 = 410, y from 12 (100%) to 260 - 36 = 224 (0%)
    assert 'cx="48" cy="224"' in svg and 'cx="410" cy="12"' in svg


def test_only_objects_matched_to_a_target_are_drawn_as_targets(tmp_path):
    # The fake trace has object 1 matched to instance 5 (the target) and object 3 matched to instance 9 (not).
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    assert "<title>object 1: chair (matches target instance 5)</title>" in html  # a star
    dots = marks_data(html, "objects")
    assert [3, 0.5, 2.5, "sofa"] in dots and not [d for d in dots if d[0] == 1]  # the sofa a dot
    assert "matches target instance 9" not in html


def marks_data(html: str, kind: str) -> list[list]:
    """Every marker of a kind an episode page's maps hold as data for its script, in order."""
    groups = re.findall(rf"<g data-kind=\"{kind}\" data-unit=\"[^\"]*\" data-marks='([^']*)'", html)
    return [mark for group in groups for mark in json.loads(group)]


def test_a_maps_markers_are_its_objects_candidates_and_frontiers_as_data():
    objects = [
        TraceObject(object_id=4, category="lamp", position=[1.234, 0.5, -0.001]),
        TraceObject(object_id=7, category="sofa", position=[2.0, 0.0, 3.0], matched_instance_id=47),
        TraceObject(object_id=9, category="bed", position=[5.0, 0.0, 1.0], matched_instance_id=3),
    ]
    # 47 is a target (drawn as a star by the template), 3 is not
    assert object_marks(objects, [47]) == [[4, 1.23, 0.0, "lamp"], [9, 5.0, 1.0, "bed"]]
    vvd = VVDTrace(
        candidates=[[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [2.0, 0.0, 3.006]],
        scores=[0.5, 0.125, 0.75],
        chosen=2,
        snapped=1,
    )
    # lowest score first, the best drawn last; the last candidate was moved to the nav map and is chosen
    assert vvd_marks(vvd) == [
        [1.0, 2.0, 0.12, score_color(0.125), 0, 0],
        [0.0, 1.0, 0.5, score_color(0.5), 0, 0],
        [2.0, 3.01, 0.75, score_color(0.75), 1, 1],
    ]


def test_report_numbers_frontiers_as_their_prompt_did(tmp_path):
    # The fake step 0 offered two frontiers, shown as Image 3 and Image 2, and chose the first.
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    assert "2 offered, chose Frontier 3" in html and "chose 0" not in html
    titles = [title for _, _, _, title in marks_data(html, "frontiers")]
    assert "Frontier 3 at step 0; chosen at step 0" in titles and "Frontier 2 at step 0" in titles


def test_frontiers_not_shown_and_runs_without_image_numbers_are_said_so():
    step = TraceStep(
        step=4,
        station_id=1,
        position=[0.0, 0.0, 0.0],
        frontiers=[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
        chosen_frontier=1,
        frontier_images=[2, None, 3],
    )
    assert frontier_summary(step) == "3 offered, took one not shown to the VLM"
    assert [frontier_name(step, i) for i in range(3)] == [
        "Frontier 2",
        "frontier not shown to the VLM",
        "Frontier 3",
    ]
    recorded_before = step.model_copy(update={"frontier_images": []})
    assert frontier_summary(recorded_before) == "3 offered, took one"
    assert frontier_name(recorded_before, 1) == "frontier"
    assert frontier_summary(step.model_copy(update={"chosen_frontier": None})) == "3 offered"


def test_a_frontier_offered_at_several_steps_is_one_mark_named_as_each_step_named_it():
    first = TraceStep(
        step=0,
        station_id=1,
        position=[0.0, 0.0, 0.0],
        frontiers=[[1.0, 0.0, 2.0], [3.0, 0.0, 0.0]],
        chosen_frontier=1,
        frontier_images=[2, 3],
    )
    # the next step offers the first frontier again (4 mm off: the same centimetre) and one new, choosing it
    second = first.model_copy(
        update={"step": 1, "frontiers": [[5.0, 0.0, 5.0], [1.004, 0.0, 2.0]], "chosen_frontier": 1}
    )
    marks = frontier_marks([first, second])
    assert [(m.x, m.z, m.chosen, m.title) for m in marks] == [
        (1.0, 2.0, True, "Frontier 2 at step 0; Frontier 3 at step 1; chosen at step 1"),
        (3.0, 0.0, True, "Frontier 3 at step 0; chosen at step 0"),
        (5.0, 5.0, False, "Frontier 2 at step 1"),
    ]
    # offered under one number at steps 2 to 5 but 4, chosen at the last
    later = [
        first.model_copy(update={"step": s, "frontiers": [[9.0, 0.0, 9.0]], "frontier_images": [1]})
        for s in (2, 3, 5)
    ]
    later[-1] = later[-1].model_copy(update={"chosen_frontier": 0})
    assert frontier_marks(later)[0].title == "Frontier 1 at steps 2, 3, 5; chosen at step 5"
    assert frontier_marks(later)[0].data == [9.0, 9.0, 1, "Frontier 1 at steps 2, 3, 5; chosen at step 5"]


def test_number_runs_of_three_or_more_are_written_as_their_ends():
    assert number_ranges([1, 2, 3, 5, 7, 8]) == "1-3, 5, 7, 8"
    assert number_ranges([4]) == "4" and number_ranges([]) == ""
    assert number_ranges([0, 1, 2, 3, 9, 10, 11]) == "0-3, 9-11"


def test_floor_coordinates_are_written_to_the_centimetre():
    written = [svg_coordinate(v) for v in (4.617, 2.0, -0.001, -1.25, 0.5914)]
    assert written == ["4.62", "2", "0", "-1.25", "0.59"]


def test_key_images_carry_the_image_numbers_of_their_prompt(tmp_path):
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    first, second = run.decisions()[0].image_hashes  # every fake call attaches the two images in this order
    call = re.search(r'<div class="call"><small>find_target</small>(.*?)</div></div>', html)
    assert '<span class="strip" data-images="1:0 2:1">' in call.group(1)
    # the page's table names the images by hash, the first drawn first (then the second call's "as above")
    assert strip_items(run.path / "report" / "episodes" / "s0-e0.html")[:2] == [
        ("1", first, True),
        ("2", second, True),
    ]
    assert "Images 1, 2 as above" in html


NODE = shutil.which("node")

PAGE_SCRIPT_RUNNER = r"""
// Runs the report's page script (argv[2]) against a minimal DOM of an episode page (argv[1]) and prints, as
// JSON, the strips and the map marker groups it filled.
const fs = require("fs");
const html = fs.readFileSync(process.argv[1], "utf8");
class Element {
  constructor(tag) {
    Object.assign(this, { tag, className: "", textContent: "", dataset: {}, attributes: {}, children: [] });
  }
  append(...children) { this.children.push(...children); }
  prepend(...children) { this.children.unshift(...children); }
  setAttribute(name, value) { this.attributes[name] = value; }
}
function elements(pattern) {
  return [...html.matchAll(pattern)].map((match) => {
    const element = new Element("span");
    for (const [, name, double, single] of match[1].matchAll(/data-(\w+)=(?:"([^"]*)"|'([^']*)')/g)) {
      element.dataset[name] = double ?? single;
    }
    return element;
  });
}
const strips = elements(/<span class="strip"([^>]*)>/g);
const groups = elements(/<g( data-kind[^>]*)>/g);
const table = html.match(/<script type="application\/json" id="page-images">(.*?)<\/script>/s);
globalThis.document = {
  getElementById: () => (table ? { textContent: table[1] } : null),
  querySelectorAll: (selector) => ({ ".strip": strips, "[data-marks]": groups })[selector],
  createElement: (tag) => new Element(tag),
  createElementNS: (namespace, tag) => new Element(tag),
};
eval(fs.readFileSync(process.argv[2], "utf8"));
const plain = (e) => ({ ...e, children: e.children.map(plain) });
console.log(JSON.stringify({ strips: strips.map(plain), groups: groups.map(plain) }));
"""


def run_page_script(page: Path) -> dict:
    """What the report's page script draws on an episode page (:data:`PAGE_SCRIPT_RUNNER`)."""
    script = page.parent.parent / "page.js"
    drawn = subprocess.run(
        [NODE, "-e", PAGE_SCRIPT_RUNNER, str(page), str(script)], capture_output=True, text=True, check=True
    )
    return json.loads(drawn.stdout)


def figures_drawn(element: dict) -> list[tuple[str, str, str | None]]:
    """(caption, link, thumbnail or None) of each figure under a drawn element, in order."""
    if element["tag"] == "figure":
        link = element["children"][0]
        image = link["children"][0]["src"] if link["children"] else None
        return [(element["children"][1]["textContent"], link["href"], image)]
    return [figure for child in element["children"] for figure in figures_drawn(child)]


@pytest.mark.skipif(NODE is None, reason="runs the page's script with node")
def test_the_episode_pages_script_draws_each_strip_as_its_data_says(tmp_path):
    run = sample_sized_run(tmp_path / "run")
    write_report(run.path)
    page = run.path / "report" / "episodes" / "e0.html"
    strips = run_page_script(page)["strips"]
    figures = [figure for strip in strips for figure in figures_drawn(strip)]
    # the first 8 of a call's 10 new images as linked thumbnails, the other 2 behind "2 more" as links
    assert [strip["children"][-1]["children"][0]["textContent"] for strip in strips] == ["2 more"] * 6
    expected = [
        (f"Image {number}", f"../../images/{sha}.jpg", f"../images/{sha}.webp" if shown else None)
        for number, sha, shown in strip_items(page)
    ]
    assert figures == expected and len(figures) == 3 * 2 * 10
    assert all((page.parent / link).is_file() for _, link, _ in figures)
    assert all((page.parent / image).is_file() for _, _, image in figures if image)


@pytest.mark.skipif(NODE is None, reason="runs the page's script with node")
def test_the_page_script_draws_each_maps_markers_from_their_data(tmp_path):
    run = small_run(tmp_path)
    write_report(run.path)
    groups = run_page_script(run.path / "report" / "episodes" / "s0-e0.html")["groups"]
    drawn = {}
    for group in groups:
        unit = float(group["dataset"]["unit"])
        marks = json.loads(group["dataset"]["marks"])
        assert len(group["children"]) == len(marks)  # the template's own elements are not in the fake DOM
        for mark, child in zip(marks, group["children"], strict=True):
            drawn.setdefault(group["dataset"]["kind"], []).append((mark, unit, child))
    # the fake trace's object 3 (a sofa, matched to no target) as a dot sized 1.1 units, named
    mark, unit, dot = next(d for d in drawn["objects"] if d[0][0] == 3)
    assert dot["tag"] == "circle" and dot["children"][0]["textContent"] == "object 3: sofa"
    assert float(dot["attributes"]["cx"]) == mark[1] and float(dot["attributes"]["cy"]) == mark[2]
    assert float(dot["attributes"]["r"]) == pytest.approx(1.1 * unit)
    # a frontier as a diamond of half-diagonal 1.414 units around its place, filled when chosen
    assert drawn["frontiers"]
    for (x, z, chosen, title), unit, diamond in drawn["frontiers"]:
        r = 1.414 * unit
        top, *sides = diamond["attributes"]["d"][1:-1].split("l")
        assert [float(v) for v in top.split(",")] == pytest.approx([x, z - r])
        moves = [float(v) for move in sides[0].split() for v in move.split(",")]
        assert moves == pytest.approx([r, r, -r, r, -r, -r])
        assert diamond["attributes"]["fill"] == ("#8e44ad" if chosen else "none")
        assert diamond["children"][0]["textContent"] == title
    # VVD's candidates, lowest score first: the chosen one (0.97) last, larger, outlined and said chosen
    candidates = [(mark, child) for mark, _, child in drawn["vvd"][:3]]
    assert [child["children"][0]["textContent"] for _, child in candidates] == [
        "visibility 0.05",
        "visibility 0.83",
        "visibility 0.97 (chosen)",
    ]
    (best, circle), unit = candidates[-1], drawn["vvd"][2][1]
    assert circle["attributes"]["fill"] == best[3] == score_color(0.97)
    assert circle["attributes"]["stroke"] == "#000" and "stroke" not in candidates[0][1]["attributes"]
    assert float(circle["attributes"]["r"]) == pytest.approx(1.5 * unit)


def test_answers_wrap_between_words(tmp_path):
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    style = (run.path / "report" / "style.css").read_text()
    assert "word-break:break-word" not in style  # it lets a table squeeze a column down to single letters
    assert "pre{white-space:pre-wrap;overflow-wrap:break-word;" in style
    assert "td.calls{min-width:20em" in style and '<td class="t calls"><div class="call">' in html


def test_report_places_have_stable_anchors(tmp_path):
    run = make_run(
        tmp_path / "run",
        episodes={f"e{i}": [make_result(f"e{i}", 0, "object", 0.1, 1.0, 1.0)] for i in range(3)},
    )
    index = write_report(run.path, max_subtasks=1).read_text()
    assert '<section class="subtask" id="subtask-e0-0">' in episode_html(run, "e0")
    assert '<tr id="subtask-e0-0"><td class="t"><a href="report/episodes/e0.html#subtask-e0-0">' in index
    assert '<tr id="subtask-e1-0">' in index and '<tr id="subtask-e2-0">' in index  # listed, not drawn
    assert not (run.path / "report" / "episodes" / "e1.html").exists()
    odd = [subtask_anchor("../scene a/ep:1", 2), subtask_anchor("../scene a/ep;1", 2)]
    assert all(re.fullmatch(r"subtask-[A-Za-z0-9._-]+-2", a) for a in odd) and odd[0] != odd[1]


# ------------------------------------------------------------------------------------- the story of a subtask


class CollapsedText(HTMLParser):
    """The text of a page, each piece with whether it lies inside a <details> (collapsed until clicked)."""

    def __init__(self):
        super().__init__()
        self.depth = 0
        self.pieces: list[tuple[str, bool]] = []

    def handle_starttag(self, tag, attrs):
        self.depth += tag == "details"

    def handle_endtag(self, tag):
        self.depth -= tag == "details"

    def handle_data(self, data):
        if data.strip():
            self.pieces.append((data.strip(), self.depth > 0))


def visible_text(html: str) -> str:
    parser = CollapsedText()
    parser.feed(html)
    return " ".join(text for text, collapsed in parser.pieces if not collapsed)


def tiny_story_run(tmp_path):
    """A hand-made run over the tiny dataset's episodes: tiny0-e0 #0 (object goal, chair) succeeds, #1
    (description goal, the table) stops at the chair, tiny0-e1 #0 (image goal) runs out of route."""
    dataset = write_tiny_dataset(tmp_path / "tiny")
    episodes = {
        "tiny0-e0": [
            make_result("tiny0-e0", 0, "object", 3.55e-16, 1.0, 1.0, goal_category="chair", target_ids=[1]),
            make_result(
                "tiny0-e0",
                1,
                "description",
                1.2,
                2.0,
                2.0,
                goal_category="table",
                target_ids=[47],
                target_seen=True,
                chosen_object_id=1,
                chosen_category="chair",
                wall_time_s=1640.4,
            ),
        ],
        "tiny0-e1": [
            make_result("tiny0-e1", 0, "image", 0.8, 1.0, 3.0, goal_category="chair", stopped=False)
        ],
    }
    replies = {
        ("tiny0-e0", 1): [
            ("1, 2", [1, 2]),
            ("Object 1", {"kind": "object", "object_id": 1}),
        ]
    }
    return make_run(tmp_path / "run", episodes=episodes, replies=replies, dataset_path=str(dataset))


def test_each_subtask_opens_with_its_goal_outcome_failure_and_choice_by_name(tmp_path):
    run = tiny_story_run(tmp_path)
    write_report(run.path)
    e0 = (run.path / "report" / "episodes" / "tiny0-e0.html").read_text()
    description = e0.split('<section class="subtask" id="subtask-tiny0-e0-1">')[1]
    head = description.split('<svg class="map"')[0]  # what comes before the map
    # the description's text as the agent got it, not collapsed; the category marked as ground truth
    assert "“the table next to the chair”" in head
    assert "the table next to the chair" in visible_text(description)
    assert "category: table (ground truth, not given to the agent)" in head
    # the outcome, its failure kind (it stopped at a non-target), the choice by name, the targets as ids
    assert '<span class="fail">failure</span> <span class="kind"' in head and ">wrong_choice</span>" in head
    assert "chose <b>Object 1: chair</b>" in head and "target instances: #47 (table)" in head
    # the answers name objects, KSS's list and find_target's one (the trace's 1 is a chair, 2 a table)
    answers = re.findall(r'<div class="call"><small>\w+</small> → <b>([^<]*)</b>', description)
    assert answers == ["Objects 1: chair, 2: table", "Object 1: chair"]
    # an object goal shows its category; an image goal its picture, Image 1 of its prompts
    assert 'object goal, as the agent got it:</p>\n<p class="goal-text"><b>chair</b>' in e0
    e1 = (run.path / "report" / "episodes" / "tiny0-e1.html").read_text()
    goal_image = run.decisions()[-1].image_hashes[0]
    goal_figure = rf'<figure class="goal-image"><a href="[./]*images/{goal_image}.jpg">'
    goal_figure += r'<img src="../images/\w+.webp"'
    assert re.search(goal_figure, e1)


def test_the_index_lists_every_subtask_and_links_each_to_its_episode_page(tmp_path):
    run = tiny_story_run(tmp_path)
    index = write_report(run.path).read_text()
    rows = re.findall(r'<tr id="(subtask-[^"]+)"><td class="t"><a href="([^"]+)">', index)
    assert [anchor for anchor, _ in rows] == [
        "subtask-tiny0-e0-0",
        "subtask-tiny0-e0-1",
        "subtask-tiny0-e1-0",
    ]
    for anchor, href in rows:
        page, fragment = href.split("#")
        assert fragment == anchor and f'id="{anchor}"' in (run.path / page).read_text()
    assert sorted(p.name for p in (run.path / "report" / "episodes").iterdir()) == [
        "tiny0-e0.html",
        "tiny0-e1.html",
    ]
    # the table sorts and filters in the page itself (an inline script, no library)
    assert 'id="filter"' in index and 'class="sortable"' in index and "addEventListener" in index
    # the description's text is in its row too, for the filter
    assert "the table next to the chair" in index


def test_answers_are_said_in_words():
    names = {12: "sofa"}

    def said(template, decision, valid=True):
        call = make_decision("e", 0, 0, "reply", decision, template).model_copy(update={"valid": valid})
        return call_answer(call, names)

    assert said("kss_select", [12, 3]) == "Objects 12: sofa, 3"  # 3 is not in the graph any more
    assert said("kss_select", [3]) == "Object 3" and said("kss_select", []) == "no objects"
    assert said("find_target", {"kind": "object", "object_id": 12}) == "Object 12: sofa"
    assert said("find_target", {"kind": "continue"}) == "continue exploring"
    image = {"kind": "image", "image_index": 2, "category": "lamp"}
    assert said("find_target", image) == 'new category "lamp" in Image 2'
    assert said("explore_frontier", 3) == "Frontier 3"
    assert (
        said("verify", True) == "yes" and said("verify", False, valid=False) == "invalid answer; fallback: no"
    )


def test_numbers_are_rounded_for_people():
    assert format_number(3.55e-16, unit="m") == "0.000 m"
    assert format_number(-3.55e-16) == "0.000"  # no "-0.000"
    assert format_number(1640.4, unit="s") == "1640 s"  # from 100 on, whole numbers
    assert format_number(99.5) == "99.500" and format_number(0.12345, 2) == "0.12"
    assert format_number(0.4567, percent=True) == "45.7%"
    assert format_number(0.25, 4, signed=True) == "+0.2500" and format_number(-3, signed=True) == "-3"
    assert format_number(12) == "12" and format_number(None) == "-" and format_number(True) == "yes"
    assert format_number(1.64e20) == "164000000000000000000"  # never an exponent


def test_the_pages_print_no_exponents(tmp_path):
    run = tiny_story_run(tmp_path)
    index = write_report(run.path).read_text()
    e0 = (run.path / "report" / "episodes" / "tiny0-e0.html").read_text()
    assert "distance to goal 0.000 m" in e0 and "e-16" not in e0
    assert not re.search(r"\d\.?\d*e[+-]\d", visible_text(index) + visible_text(e0))


# ------------------------------------------------------------------------------------- size


SAMPLE_FRAMES = sorted((Path(__file__).parent.parent / "datasets/sample/scenes/s0/rgb").glob("*.jpg"))


def sample_sized_run(path, *, episodes=2, subtasks=3, calls=2, images_per_call=10, frames=None):
    """Two episodes of three subtasks whose two calls (one per step of the fake trace) each attach ten of
    the sample's 256 x 256 frames (20 distinct images a subtask; ``frames``, when given, in that order)
    and carry a 3000-character prompt."""
    run = RunFolder(path)
    episode_ids = [f"e{e}" for e in range(episodes)]
    run.write_manifest({"success_distance": 0.25, "episode_ids": episode_ids, "status": "done"})
    frames = iter(SAMPLE_FRAMES * 10 if frames is None else frames)
    for episode_id in episode_ids:
        results, decisions, traces = [], [], []
        for index in range(subtasks):
            results.append(make_result(episode_id, index, "object", 0.1, 2.0, 4.0))
            hashes = []
            for step in range(calls):
                shown = []
                for frame in [next(frames) for _ in range(images_per_call)]:
                    data = frame.read_bytes()
                    shown.append(hashlib.sha256(data).hexdigest())
                    run.store_image(shown[-1], data)
                reply = ("Object 1", {"kind": "object", "object_id": 1})
                decisions.append(
                    make_decision(episode_id, index, step, *reply, image_hashes=shown, text="x" * 3000)
                )
                hashes += shown
            traces.append(make_trace(episode_id, index, hashes[:2], ["Object 1"] * calls))
        run.write_episode(
            EpisodeRecord(
                episode_id=episode_id, scene="s0", results=results, decisions=decisions, traces=traces
            )
        )
    return run


def test_an_image_linked_in_one_subtask_and_drawn_in_a_later_one_has_its_thumbnail(tmp_path):
    # subtask 0's call links its 9th and 10th images; subtask 1's call draws the 10th again as its Image 1
    order = [*SAMPLE_FRAMES[:10], SAMPLE_FRAMES[9], *SAMPLE_FRAMES[10:19]]
    run = sample_sized_run(tmp_path / "run", episodes=1, subtasks=2, calls=1, frames=order)
    write_report(run.path)
    page = run.path / "report" / "episodes" / "e0.html"
    again = hashlib.sha256(SAMPLE_FRAMES[9].read_bytes()).hexdigest()
    items = strip_items(page)
    assert ("10", again, False) in items and ("1", again, True) in items
    files = strip_files(page)
    assert run.path / "report" / "images" / f"{again}.webp" in [f.resolve() for f in files]
    assert all(f.is_file() for f in files)


def report_bytes(index: Path) -> int:
    """The report's size: its index, episode pages and image files, thumbnails included (the run's own
    images/, which its thumbnails link to, not counted: the run stores them, once each, whether or not a
    report is built)."""
    folder = index.with_suffix("")
    return index.stat().st_size + sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def test_the_report_weighs_a_tenth_of_the_inlined_one_per_subtask_besides_its_thumbnails(tmp_path):
    # The report as it was before (one page; thumbnails 160 px wide inlined as data URIs, prompts up to
    # 4000 characters, the maps' rasters inlined) weighed 757906 bytes for this run: 126318 a subtask.
    run = sample_sized_run(tmp_path / "run")
    index = write_report(run.path)
    thumbnails = list((run.path / "report" / "images").glob("*.webp"))
    assert report_bytes(index) - sum(t.stat().st_size for t in thumbnails) <= 6 * 126318 / 10
    # the thumbnails: one per image drawn (each call's first 8 of its 10), 64 px wide, under 1 KB each
    # (with them the report is 17 KB a subtask, 0.14 of the inlined one)
    assert len(thumbnails) == 6 * 2 * 8
    for thumbnail in thumbnails:
        image = cv2.imdecode(np.frombuffer(thumbnail.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        assert image.shape[1] == 64 and thumbnail.stat().st_size < 1024
    # and every image it shows is a file that exists
    pages = [index, *(run.path / "report" / "episodes").glob("*.html")]
    references = [target for page in pages for target in local_references(page)]
    # each call's first 8 images drawn (a thumbnail and its link), its other 2 linked: 6 subtasks x 2 calls
    assert sum(t.suffix == ".jpg" for t in references) == 6 * 2 * 10 and all(t.is_file() for t in references)
    assert sum(t.suffix == ".webp" for t in references) == 6 * 2 * 8


def test_a_long_subtask_keeps_its_steps_collapsed(tmp_path):
    # STEPS_SHOWN_OPEN = 4: two steps are shown open, six behind a click (its calls' images with them)
    run = small_run(tmp_path)
    record = run.read_episodes()[0]
    trace = record.traces[0]
    steps = [trace.steps[i % 2].model_copy(update={"step": i}) for i in range(6)]
    long = record.model_copy(update={"traces": [trace.model_copy(update={"steps": steps}), record.traces[1]]})
    run.write_episode(long)
    write_report(run.path)
    sections = episode_html(run).split('<section class="subtask"')[1:]
    assert (
        "<details><summary>6 decision steps, 2 VLM calls: answers and images</summary><table>" in sections[0]
    )
    assert "decision steps" not in sections[1] and "<table><tr><th>step</th>" in sections[1]
