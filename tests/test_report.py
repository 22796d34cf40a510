"""The report: an index (report.html) and a page per episode, escaped, its images files that exist, drawn
with or without the dataset's nav map."""

from __future__ import annotations

import json
import re
import urllib.parse
from pathlib import Path

import numpy as np
from eval_fakes import make_result, make_run

from msgnav_replay.eval import TraceStep, subtask_anchor, write_report
from msgnav_replay.eval._drawing import score_color
from msgnav_replay.eval._report import frontier_summary, frontier_title, threshold_curve_svg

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
    """The files a page's src and href attributes name (links within a page left out)."""
    targets = re.findall(r'(?:src|href)="([^"#][^"]*)"', page.read_text())
    return [page.parent / urllib.parse.unquote(t.split("#")[0]) for t in targets]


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
    # the only script is the index's own table script, inline; no external resource, no inlined image
    assert html["report.html"].count("<script") == 1 and "<script>" in html["report.html"]
    assert all("<script" not in text for name, text in html.items() if name != "report.html")
    for text in html.values():
        assert not re.search(r"https?://|<link|@import|data:image", text)
    # every image and link is a file that exists: the run's two stored images, the maps' PNGs
    references = [target for page in pages for target in local_references(page)]
    assert references and all(target.is_file() for target in references)
    shown = {t.resolve() for t in references if t.suffix == ".jpg"}
    assert shown == {p.resolve() for p in (run.path / "images").glob("*.jpg")} and len(shown) == 2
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
    assert "object 1: chair (matches target instance 5)" in html
    assert "object 3: sofa" in html and "matches target instance 9" not in html


def test_report_numbers_frontiers_as_their_prompt_did(tmp_path):
    # The fake step 0 offered two frontiers, shown as Image 3 and Image 2, and chose the first.
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    assert "2 offered, chose Frontier 3" in html and "chose 0" not in html
    assert "<title>step 0: Frontier 3 (chosen)</title>" in html
    assert "<title>step 0: Frontier 2</title>" in html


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
    assert [frontier_title(step, i) for i in range(3)] == [
        "step 4: Frontier 2",
        "step 4: frontier not shown to the VLM (chosen)",
        "step 4: Frontier 3",
    ]
    recorded_before = step.model_copy(update={"frontier_images": []})
    assert frontier_summary(recorded_before) == "3 offered, took one"
    assert frontier_title(recorded_before, 1) == "step 4: frontier (chosen)"
    assert frontier_summary(step.model_copy(update={"chosen_frontier": None})) == "3 offered"


def test_key_images_carry_the_image_numbers_of_their_prompt(tmp_path):
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    first, second = run.decisions()[0].image_hashes  # every fake call attaches the two images in this order
    call = re.search(r'<div class="call"><span class="small">find_target</span>(.*?)</div></div>', html)
    shown = re.findall(r'<img src="../../images/(\w+).jpg" alt="(Image \d+)"', call.group(1))
    assert shown == [(first, "Image 1"), (second, "Image 2")]


def test_answers_wrap_between_words(tmp_path):
    run = small_run(tmp_path)
    write_report(run.path)
    html = episode_html(run)
    assert "word-break:break-word" not in html  # it lets a table squeeze a column down to single letters
    assert "pre{white-space:pre-wrap;overflow-wrap:break-word;" in html
    assert "td.calls{min-width:20em" in html and '<td class="t calls"><div class="call">' in html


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
