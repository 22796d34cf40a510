"""A run folder written before the records became pydantic models (tests/data/run-a0189cf) still reads,
rewrites byte for byte, scores, reports and compares with the same figures, and resumes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.eval import FAILURE_KINDS, RESULTS_SCHEMA, RunFolder, deterministic_table, to_json
from msgnav_replay.eval._runfolder import dumps_json
from msgnav_replay.replay._run import dataset_content_hash

OLD_RUN = Path(__file__).parent / "data" / "run-a0189cf"
UNCOUNTED = {
    "key_images": None,
    "capped_queries": None,
    "error_source": None,
    "rejected_targets": None,
    "vvd_widened": None,
    "vvd_fallback": None,
}
"""Result fields the old run did not record: None, not 0 (the key images and the last miles' widenings
and fallbacks were not counted then)."""
UNRECORDED_CALL = {
    "invalid_answers": None,
    "repairs": None,
    "truth": None,
    "variables": None,
    "provider_context": None,
    "context_sha256": None,
}
"""Decision fields the old run did not record (per-call counts, the ground truth at the call, the template
variables and the local provider's context that re-render it, and the file that keeps those two)."""
OLD_FAILURES = {("tiny0-e0", 0): "last_mile", ("tiny0-e0", 1): "wrong_choice", ("tiny0-e1", 0): "not_chosen"}
"""The old run's failures, by hand from its rows: e0#0 stopped at a target chosen 0.53 m from the goal
(> 0.25 m); e0#1 stopped at a non-target; e1#0 saw the target, never chose it, and explored everything."""


def upgraded_summary(old: dict) -> dict:
    """The old summary.json as today's layout holds the same figures (summary format 3): the all-prompts
    images per query renamed ``images_per_prompt``, the KSS and per-prompt figures the old records cannot
    give, the failure kinds, the rule it was scored by (``stop``, the only one then), no protocol, and each
    group's SR under both rules: ``sr_stop`` its SR, ``sr_any_stop`` the share of its rows of
    results.parquet whose distance at the end is below the success distance."""
    vlm = dict(old["vlm"])
    vlm["images_per_prompt"] = vlm.pop("images_per_query")
    queries = vlm["calls_by_template"].get("find_target", 0)
    kss = {"find_target_queries": queries, "key_images": None, "key_images_per_query": None}
    failures = dict.fromkeys(FAILURE_KINDS, 0) | {"last_mile": 1, "wrong_choice": 1, "not_chosen": 1}
    calls = vlm["calls_by_template"]
    unrecorded = {"invalid_answers": None, "repairs": None}  # no truth either: every figure undefined
    templates = {
        "explore_frontier": {"calls": 0, "invalid_answers": 0, "repairs": 0, "regret_m": None, "choices": 0},
        "find_target": {
            "calls": calls["find_target"],
            **unrecorded,
            "precision": None,
            "recall": None,
            "named_object": 0,
            "target_shown": 0,
        },
        "kss_select": {
            "calls": calls["kss_select"],
            **unrecorded,
            "target_kept": None,
            "calls_with_target": 0,
        },
        "verify": {"calls": calls["verify"], **unrecorded, "confusion": {"tp": 0, "fp": 0, "tn": 0, "fn": 0}},
    }
    rows = pq.read_table(OLD_RUN / "results.parquet").to_pylist()

    def any_stop(goal_type: str | None) -> float | None:
        group = [r for r in rows if goal_type in (None, r["goal_type"])]
        near = [
            r["distance_to_goal"] is not None and r["distance_to_goal"] < old["success_distance"]
            for r in group
        ]
        return sum(near) / len(near) if near else None

    def with_rules(group: dict, goal_type: str | None) -> dict:
        return {**group, "sr_stop": group["sr"], "sr_any_stop": any_stop(goal_type)}

    by_goal_type = {g: with_rules(group, g) for g, group in old["by_goal_type"].items()}
    overall = with_rules(old["overall"], None) | {
        "vlm_error_subtasks": 0,
        "sr_without_vlm_errors": old["overall"]["sr"],
    }
    return {
        **old,
        "format": 3,
        "success_rule": "stop",
        "protocol": None,
        "overall": overall,
        "by_goal_type": by_goal_type,
        "vlm": vlm,
        "kss": {**kss, "capped_queries": None},
        "failures": failures,
        "templates": templates,
        "vvd": {"decisions": 0, "widened": 0, "fallbacks": 0},  # no result records its last mile
    }


@pytest.fixture
def old_run(tmp_path) -> Path:
    """A copy of the old run folder (the tests write into it)."""
    return Path(shutil.copytree(OLD_RUN, tmp_path / "run"))


def test_old_episode_files_rewrite_byte_for_byte_but_for_the_fields_they_lack(old_run):
    # Written again, an old episode file is the same bytes with one key more per trace step:
    # frontier_images, empty (those runs did not keep the numbers), one per VVD trace, widened (0: the
    # rings never widened then), and four per result: key_images, capped_queries, vvd_widened and
    # vvd_fallback, null (not counted then).
    folder = RunFolder(old_run)
    for path in sorted(folder.episodes_dir.glob("*.json")):
        old = json.loads(path.read_text())
        assert dumps_json(old, indent=None) + "\n" == path.read_text()  # the old file is canonical JSON
        for trace in old["traces"]:
            for step in trace["steps"]:
                step["frontier_images"] = []
        for trace in old["traces"]:
            if trace.get("vvd") is not None:
                trace["vvd"]["widened"] = 0
        for result in old["results"]:
            result.update(UNCOUNTED, failure=None)  # an episode file is not rescored: no kind until scored
        for decision in old["decisions"]:
            decision.update(UNRECORDED_CALL)
        rewritten = dumps_json(to_json(folder.read_episode_file(path)), indent=None) + "\n"
        assert rewritten == dumps_json(old, indent=None) + "\n", path.name


def test_finalize_of_an_old_run_rewrites_its_figures_unchanged(old_run):
    RunFolder(old_run).finalize()
    old_calls = (OLD_RUN / "decisions.jsonl").read_text().splitlines()
    expected_calls = [dumps_json({**json.loads(line), **UNRECORDED_CALL}, indent=None) for line in old_calls]
    assert (old_run / "decisions.jsonl").read_text().splitlines() == expected_calls
    summary = (old_run / "summary.json").read_text()
    assert summary == dumps_json(upgraded_summary(json.loads((OLD_RUN / "summary.json").read_text()))) + "\n"
    old, new = pq.read_table(OLD_RUN / "results.parquet"), pq.read_table(old_run / "results.parquet")
    # Today's columns (names, order, arrow types, nullability): the old ones, null counts and the failures.
    assert RESULTS_SCHEMA.equals(new.schema)
    assert new.drop_columns([*UNCOUNTED, "failure"]).equals(old)
    assert all(new.column(name).null_count == new.num_rows for name in UNCOUNTED)
    kinds = {(r["episode_id"], r["subtask_index"]): r["failure"] for r in new.to_pylist()}
    assert kinds == OLD_FAILURES


def test_score_report_and_compare_read_an_old_run(old_run):
    runner = CliRunner()
    scored = runner.invoke(main, ["score", str(old_run), "--json"])
    assert scored.exit_code == 0, scored.output
    assert json.loads(scored.output) == upgraded_summary(json.loads((OLD_RUN / "summary.json").read_text()))
    reported = runner.invoke(main, ["report", str(old_run)])
    assert reported.exit_code == 0, reported.output
    pages = (old_run / "report" / "episodes").glob("*.html")
    assert sum(page.read_text().count('<section class="subtask"') for page in pages) == 3
    compared = runner.invoke(main, ["compare", str(OLD_RUN), str(old_run), "--json"])
    assert compared.exit_code == 0, compared.output
    assert json.loads(compared.output)["changes"] == []


def test_resume_of_an_old_run_keeps_its_finished_episodes_and_replays_the_missing_one(old_run, tmp_path):
    dataset = write_tiny_dataset(tmp_path / "tiny")
    manifest = json.loads((old_run / "manifest.json").read_text())
    # The dataset is written afresh here: point the run at it (its image bytes may differ by encoder).
    manifest.update(dataset_path=str(dataset), dataset_hash=dataset_content_hash(dataset))
    (old_run / "manifest.json").write_text(json.dumps(manifest))
    kept = (old_run / "episodes" / "tiny0-e0.json").read_bytes()
    (old_run / "episodes" / "tiny0-e1.json").unlink()

    result = CliRunner().invoke(main, ["eval", str(dataset), "--resume", str(old_run), "--quiet"])
    assert result.exit_code == 0, result.output
    assert (old_run / "episodes" / "tiny0-e0.json").read_bytes() == kept  # finished: not replayed
    # The missing episode is replayed by today's code, with the run's recorded configuration: its rows are
    # those of a fresh run of that episode; the finished episode's rows are the old run's.
    fresh = tmp_path / "fresh"
    config = tmp_path / "config.json"
    config.write_text(json.dumps(manifest["config"]))
    result = CliRunner().invoke(
        main,
        [
            "eval",
            str(dataset),
            "--out",
            str(fresh),
            "--episodes",
            "tiny0-e1",
            "--config",
            str(config),
            "--mode",
            manifest["mode"],
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output

    def rows(run: Path, episode: str) -> list[dict]:
        table = deterministic_table(pq.read_table(run / "results.parquet"))
        return [row for row in table.to_pylist() if row["episode_id"] == episode]

    counters = ("cache_hits", "vlm_requests", "cost_usd")  # the resumed run and the fresh one share no cache
    assert [{k: v for k, v in r.items() if k not in counters} for r in rows(old_run, "tiny0-e1")] == [
        {k: v for k, v in r.items() if k not in counters} for r in rows(fresh, "tiny0-e1")
    ]
    assert rows(old_run, "tiny0-e0") == [
        {**row, **UNCOUNTED, "failure": OLD_FAILURES[("tiny0-e0", row["subtask_index"])]}
        for row in rows(OLD_RUN, "tiny0-e0")
    ]
