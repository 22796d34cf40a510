"""compare (and the score / report / compare commands) on two hand-made runs."""

from __future__ import annotations

import json
import re

import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner
from eval_fakes import make_result, make_run

from msgnav_replay.cli import main
from msgnav_replay.eval import (
    MetricDelta,
    compare_runs,
    format_comparison,
    write_comparison_html,
    write_report,
)


def run_pair(tmp_path):
    # e0#0: success in both, same calls. e0#1: fails in A, succeeds in B; its 2nd call's reply differs.
    # e1#0: succeeds in A, fails in B with identical calls (a navigation change). e2 exists only in B.
    a = make_run(
        tmp_path / "a",
        episodes={
            "e0": [
                make_result("e0", 0, "object", 0.1, 2.0, 4.0),
                make_result("e0", 1, "image", 0.9, 1.0, 1.0),
            ],
            "e1": [make_result("e1", 0, "description", 0.2, 1.0, 2.0)],
        },
        replies={("e0", 1): [("Object 1", {"object": 1}), ("Frontier 0", {"frontier": 0})]},
    )
    b = make_run(
        tmp_path / "b",
        episodes={
            "e0": [
                make_result("e0", 0, "object", 0.1, 2.0, 4.0),
                make_result("e0", 1, "image", 0.2, 1.0, 2.0),
            ],
            "e1": [make_result("e1", 0, "description", 0.7, 1.0, 2.0)],
            "e2": [make_result("e2", 0, "object", 0.1, 1.0, 1.0)],
        },
        replies={
            ("e0", 1): [("Object 1", {"object": 1}), ("<img src=x onerror=alert(1)> Object 4", {"object": 4})]
        },
    )
    return a, b


def test_metric_deltas_and_changed_subtasks(tmp_path):
    a, b = run_pair(tmp_path)
    comparison = compare_runs(a.path, b.path)
    metrics = {m.name: m for m in comparison.metrics}
    # A: 2 of 3 succeed (e0#0, e1#0); B: 3 of 4 (e0#0, e0#1, e2#0)
    assert metrics["overall.sr"].a == pytest.approx(2 / 3) and metrics["overall.sr"].b == pytest.approx(3 / 4)
    assert metrics["overall.sr"].delta == pytest.approx(3 / 4 - 2 / 3)
    # image goals: A 0/1, B 1/1 with SPL 1/max(1, 2) = 0.5
    assert (metrics["by_goal_type.image.sr"].delta, metrics["by_goal_type.image.spl"].b) == (1.0, 0.5)
    assert metrics["by_goal_type.description.sr"].delta == -1.0
    assert metrics["sr_at_threshold.1.0"].a == 1.0  # all of A's distances are below 1 m
    assert [(c.episode_id, c.subtask_index, c.kind) for c in comparison.changes] == [
        ("e0", 1, "gained"),
        ("e1", 0, "lost"),
        ("e2", 0, "only in B"),
    ]
    gained, lost, _ = comparison.changes
    assert gained.first_difference.index == 1 and gained.first_difference.reason == "decision"
    assert gained.first_difference.b.raw_reply.endswith("Object 4")
    assert lost.first_difference is None
    assert comparison.common_subtasks == 3 and comparison.identical_decisions == 2


def test_text_and_html_outputs(tmp_path):
    a, b = run_pair(tmp_path)
    comparison = compare_runs(a.path, b.path)
    text = format_comparison(comparison)
    assert "e0#1 [gained]" in text and "first differing call #1 (step 1, find_target): decision" in text
    assert "e1#0 [lost]" in text and "every VLM call agrees" in text
    html = write_comparison_html(comparison, tmp_path / "cmp.html").read_text()
    assert "<img src=x" not in html and "&lt;img src=x onerror=alert(1)&gt; Object 4" in html


def test_compare_page_draws_both_runs_maps_and_the_first_differing_calls_images(tmp_path):
    a, b = run_pair(tmp_path)
    page = write_comparison_html(compare_runs(a.path, b.path), tmp_path / "pages" / "cmp.html")
    html = page.read_text()
    changes = html.split('<div class="change">')[1:]
    assert len(changes) == 3
    gained, lost, only_b = changes
    # e0#1 and e1#0 are in both runs: two maps side by side; e2#0 only in B: one
    assert gained.count('<svg class="map"') == 2 and lost.count('<svg class="map"') == 2
    assert only_b.count('<svg class="map"') == 1 and "run A (no such subtask)" in only_b
    # the first differing call (#1) with each run's two images, from each run's own images folder
    (first_a, second_a), (first_b, second_b) = a.decisions()[1].image_hashes, b.decisions()[1].image_hashes
    images_row = re.search(r'<td class="t">images</td>(.*?)</tr>', gained, re.S).group(1)
    shown = re.findall(r'<a href="([^"]+)"><img src="([^"]+)"[^>]*></a><figcaption>(Image \d)<', images_row)
    assert shown == [
        (f"../a/images/{first_a}.jpg", f"cmp/images/{first_a}.webp", "Image 1"),
        (f"../a/images/{second_a}.jpg", f"cmp/images/{second_a}.webp", "Image 2"),
        (f"../b/images/{first_b}.jpg", f"cmp/images/{first_b}.webp", "Image 1"),
        (f"../b/images/{second_b}.jpg", f"cmp/images/{second_b}.webp", "Image 2"),
    ]
    # the maps' rasters are files beside the page, named by content; every reference resolves
    targets = re.findall(r'(?:src|href)="([^"#][^"]*)"', html)
    assert targets and all((page.parent / t.split("#")[0]).is_file() for t in targets)
    assert any(t.startswith("cmp/images/") and t.endswith(".png") for t in targets)


def test_first_difference_when_one_run_made_more_calls(tmp_path):
    a, b = run_pair(tmp_path)
    c = make_run(
        tmp_path / "c",
        episodes={
            "e0": [
                make_result("e0", 0, "object", 0.1, 2.0, 4.0),
                make_result("e0", 1, "image", 0.2, 1.0, 2.0),
            ],
            "e1": [make_result("e1", 0, "description", 0.2, 1.0, 2.0)],
        },
        replies={("e0", 1): [("Object 1", {"object": 1})]},
    )
    change = compare_runs(a.path, c.path).changes[0]
    assert (change.kind, change.first_difference.index, change.first_difference.reason) == (
        "gained",
        1,
        "only in A",
    )


def test_score_command_recomputes_without_writing(tmp_path):
    a, _ = run_pair(tmp_path)
    runner = CliRunner()
    result = runner.invoke(main, ["score", str(a.path), "--success-distance", "1.0", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    # at 1.0 m all three of A's subtasks succeed; SPL = (2/4 + 1/1 + 1/2) / 3
    assert summary["overall"]["sr"] == 1.0 and summary["overall"]["spl"] == pytest.approx(2 / 3)
    assert not (a.path / "summary.json").exists()
    result = runner.invoke(main, ["score", str(a.path), "--write"])
    assert result.exit_code == 0, result.output
    # at the run's own 0.25 m: SR 2/3, SPL (2/4 + 0 + 1/2) / 3 = 1/3, as fractions with 3 decimals like eval
    assert ["overall", "3", "0.667", "0.333"] in [line.split() for line in result.output.splitlines()]
    assert json.loads((a.path / "summary.json").read_text())["overall"]["sr"] == pytest.approx(2 / 3)


def test_report_and_compare_commands(tmp_path):
    a, b = run_pair(tmp_path)
    runner = CliRunner()
    result = runner.invoke(main, ["report", str(a.path), "--max-subtasks", "1"])
    assert result.exit_code == 0, result.output
    assert (a.path / "report.html").is_file()
    # B holds an episode A lacks (e2): refused, unless the mismatch is allowed
    result = runner.invoke(main, ["compare", str(a.path), str(b.path), "--html", str(tmp_path / "c.html")])
    assert result.exit_code == 2 and "episodes differ (0 only in A, 1 only in B: e2)" in result.output
    html = ["--html", str(tmp_path / "c.html")]
    result = runner.invoke(main, ["compare", str(a.path), str(b.path), "--allow-mismatch", *html])
    assert result.exit_code == 0, result.output
    assert "compared on the 3 subtasks of 2 episodes both runs hold" in result.output
    assert "overall.sr" in result.output and (tmp_path / "c.html").is_file()


def test_commands_say_a_folder_that_holds_no_run_is_not_a_run_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("not a run")
    runner = CliRunner()
    for args in (
        ["score", str(tmp_path / "empty")],
        ["score", str(tmp_path / "empty"), "--success-distance", "0.25"],
        ["report", str(tmp_path / "notes")],
        ["compare", str(tmp_path / "notes"), str(tmp_path / "empty")],
    ):
        result = runner.invoke(main, args)
        assert result.exit_code == 2, (args, result.output)
        assert "not a run folder (no manifest.json, episodes/ or results.parquet)" in result.output, args
        assert "manifest.json field" not in result.output and "Traceback" not in result.output


def test_a_run_without_a_manifest_asks_for_the_success_distance(tmp_path):
    a, _ = run_pair(tmp_path)
    a.finalize()
    for name in ("manifest.json", "summary.json"):
        (a.path / name).unlink()
    result = CliRunner().invoke(main, ["score", str(a.path)])
    assert result.exit_code == 2
    assert "neither manifest.json nor summary.json gives the success distance" in result.output
    assert CliRunner().invoke(main, ["score", str(a.path), "--success-distance", "0.25"]).exit_code == 0


def unfinished_run(tmp_path, dataset_path):
    """A run of the tiny dataset's two episodes killed after the first: both its subtasks succeeded."""
    run = make_run(
        tmp_path / "run",
        episodes={
            "tiny0-e0": [
                make_result("tiny0-e0", 0, "object", 0.1, 1.0, 1.0),
                make_result("tiny0-e0", 1, "description", 0.2, 1.0, 1.0),
            ]
        },
    )
    run.update_manifest({"episode_ids": ["tiny0-e0", "tiny0-e1"], "dataset_path": str(dataset_path)})
    return run


def test_score_on_an_unfinished_run_says_how_much_is_missing_and_exits_1(tmp_path):
    dataset = write_tiny_dataset(tmp_path / "tiny")  # tiny0-e0 has 2 subtasks, tiny0-e1 one
    run = unfinished_run(tmp_path, dataset)
    result = CliRunner().invoke(main, ["score", str(run.path)])
    assert result.exit_code == 1
    assert "incomplete run: 2 of 3 subtasks (1 of 2 episodes) finished" in result.output
    assert f"msgnav-replay eval {dataset} --resume {run.path}" in result.output
    assert ["overall", "2", "1.000", "1.000"] in [line.split() for line in result.output.splitlines()]
    result = CliRunner().invoke(main, ["score", str(run.path), "--write"])
    assert result.exit_code == 1 and "nothing was written" in result.output
    assert not (run.path / "summary.json").exists() and not (run.path / "results.parquet").exists()


def test_score_counts_episodes_when_the_dataset_is_gone(tmp_path):
    run = unfinished_run(tmp_path, tmp_path / "moved")
    result = CliRunner().invoke(main, ["score", str(run.path), "--json"])
    assert result.exit_code == 1
    assert "incomplete run: 2 of ? subtasks (1 of 2 episodes) finished" in result.output


def test_compare_html_without_a_path_goes_into_the_first_run(tmp_path):
    a, b = run_pair(tmp_path)
    result = CliRunner().invoke(main, ["compare", str(a.path), str(b.path), "--html", "--allow-mismatch"])
    assert result.exit_code == 0, result.output
    assert (a.path / "compare-b.html").is_file() and f"wrote {a.path / 'compare-b.html'}" in result.output


def test_metric_changes_are_coloured_by_better_or_worse():
    # Higher SR is better, lower regret and cost are better, subtask counts have no better side.
    assert MetricDelta("overall.sr", 0.5, 0.75).change == "better"
    assert MetricDelta("sr_at_threshold.0.25", 0.5, 0.25).change == "worse"
    assert MetricDelta("frontier_regret_m.mean", 2.0, 1.5).change == "better"
    assert MetricDelta("vlm.cost_usd", 0.01, 0.02).change == "worse"
    assert MetricDelta("overall.subtasks", 3, 4).change is None
    # requests and cache hits tell what the cache held, not which run is better
    assert MetricDelta("vlm.requests", 420, 0).change is None
    assert MetricDelta("vlm.cache_hits", 0, 420).change is None
    assert MetricDelta("overall.spl", 0.5, 0.5).change is None
    assert MetricDelta("overall.sr", None, 1.0).change is None


def test_compare_page_colours_rows_and_links_each_change_to_both_reports(tmp_path):
    a, b = run_pair(tmp_path)
    for run in (a, b):
        write_report(run.path)
    comparison = compare_runs(a.path, b.path)
    html = write_comparison_html(comparison, tmp_path / "pages" / "cmp.html").read_text()
    cells = r'<td class="t">([\w.]+)</td><td>[^<]*</td><td>[^<]*</td>\s*<td(?: class="(\w+)")?>'
    rows = dict(re.findall(cells, html))
    assert rows["overall.sr"] == "better" and rows["by_goal_type.description.sr"] == "worse"
    assert rows["overall.subtasks"] == ""
    # e0#1 is in both runs, e2#0 only in B; links are relative to the page and land on the subtask's
    # section of its episode's page
    assert '<a href="../a/report/episodes/e0.html#subtask-e0-1">run A</a>' in html
    assert '<a href="../b/report/episodes/e0.html#subtask-e0-1">run B</a>' in html
    assert "run A (no such subtask)" in html
    assert '<a href="../b/report/episodes/e2.html#subtask-e2-0">run B</a>' in html
    assert 'id="subtask-e0-1"' in (a.path / "report" / "episodes" / "e0.html").read_text()
    assert 'id="subtask-e2-0"' in (b.path / "report" / "episodes" / "e2.html").read_text()


def test_score_re_scores_a_run_under_the_other_success_rule(tmp_path):
    # e0#0 stopped 0.1 m from the goal (L* 2, L 4); e0#1 ran out of route 0.2 m from it without STOP
    # (L* 1, L 2). By STOP (the run's rule): SR 1/2, SPL (2/4) / 2 = 0.25; by any-stop: SR 1, SPL
    # (2/4 + 1/2) / 2 = 0.5.
    run = make_run(
        tmp_path / "run",
        episodes={
            "e0": [
                make_result("e0", 0, "object", 0.1, 2.0, 4.0),
                make_result("e0", 1, "image", 0.2, 1.0, 2.0, stopped=False),
            ]
        },
    )
    runner = CliRunner()
    own = json.loads(runner.invoke(main, ["score", str(run.path), "--json"]).output)
    assert (own["success_rule"], own["overall"]["sr"], own["overall"]["sr_any_stop"]) == ("stop", 0.5, 1.0)
    result = runner.invoke(main, ["score", str(run.path), "--success-rule", "any-stop", "--json"])
    assert result.exit_code == 0, result.output
    other = json.loads(result.output)
    assert other["success_rule"] == "any-stop"
    assert (other["overall"]["sr"], other["overall"]["spl"]) == (1.0, 0.5)
    text = runner.invoke(main, ["score", str(run.path), "--success-rule", "any-stop"]).output
    assert "success any-stop" in text.splitlines()[0]
    assert ["overall", "2", "1.000", "0.500"] in [line.split() for line in text.splitlines()]
    bad = runner.invoke(main, ["score", str(run.path), "--success-rule", "nearby"])
    assert bad.exit_code == 2
