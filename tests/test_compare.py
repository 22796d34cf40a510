"""compare (and the score / report / compare commands) on two hand-made runs."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from eval_fakes import make_result, make_run

from msgnav_replay.cli import main
from msgnav_replay.eval import compare_runs, format_comparison, write_comparison_html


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
    assert "<img" not in html and "&lt;img src=x onerror=alert(1)&gt; Object 4" in html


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
    assert "overall" in result.output and "66.7%" in result.output  # SR 2/3 at the run's own 0.25 m
    assert json.loads((a.path / "summary.json").read_text())["overall"]["sr"] == pytest.approx(2 / 3)


def test_report_and_compare_commands(tmp_path):
    a, b = run_pair(tmp_path)
    runner = CliRunner()
    result = runner.invoke(main, ["report", str(a.path), "--max-subtasks", "1"])
    assert result.exit_code == 0, result.output
    assert (a.path / "report.html").is_file()
    result = runner.invoke(main, ["compare", str(a.path), str(b.path), "--html", str(tmp_path / "c.html")])
    assert result.exit_code == 0, result.output
    assert "overall.sr" in result.output and (tmp_path / "c.html").is_file()


def test_commands_report_bad_run_folders_in_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(main, ["score", str(tmp_path / "empty"), "--success-distance", "0.25"])
    assert result.exit_code == 2
    assert "no results" in result.output and "Traceback" not in result.output
    result = CliRunner().invoke(main, ["score", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "success_distance" in result.output
