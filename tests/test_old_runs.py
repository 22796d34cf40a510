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
from msgnav_replay.eval import RESULTS_SCHEMA, RunFolder, deterministic_table, to_json
from msgnav_replay.eval._runfolder import dumps_json
from msgnav_replay.replay._run import dataset_content_hash

OLD_RUN = Path(__file__).parent / "data" / "run-a0189cf"
UNCOUNTED = {"key_images": None, "capped_queries": None}
"""Result fields the old run did not record: None, not 0 (the key images were not counted then)."""
UNFLAGGED = {"vlm_error": False}
"""Result fields the old run did not record, read as false: its errors are not known as VLM errors."""


def upgraded_summary(old: dict) -> dict:
    """The old summary.json as today's layout holds the same figures (summary format 2): the all-prompts
    images per query renamed ``images_per_prompt``, and the KSS figures the old records cannot give."""
    vlm = dict(old["vlm"])
    vlm["images_per_prompt"] = vlm.pop("images_per_query")
    queries = vlm["calls_by_template"].get("find_target", 0)
    kss = {"find_target_queries": queries, "key_images": None, "key_images_per_query": None}
    overall = {**old["overall"], "vlm_error_subtasks": 0, "sr_without_vlm_errors": old["overall"]["sr"]}
    return {**old, "format": 2, "overall": overall, "vlm": vlm, "kss": {**kss, "capped_queries": None}}


@pytest.fixture
def old_run(tmp_path) -> Path:
    """A copy of the old run folder (the tests write into it)."""
    return Path(shutil.copytree(OLD_RUN, tmp_path / "run"))


def test_old_episode_files_rewrite_byte_for_byte_but_for_the_fields_they_lack(old_run):
    # Written again, an old episode file is the same bytes with one key more per trace step:
    # frontier_images, empty (those runs did not keep the numbers), and three per result: key_images and
    # capped_queries, null (not counted then), and vlm_error, false (not known as such then).
    folder = RunFolder(old_run)
    for path in sorted(folder.episodes_dir.glob("*.json")):
        old = json.loads(path.read_text())
        assert dumps_json(old, indent=None) + "\n" == path.read_text()  # the old file is canonical JSON
        for trace in old["traces"]:
            for step in trace["steps"]:
                step["frontier_images"] = []
        for result in old["results"]:
            result.update(UNCOUNTED | UNFLAGGED)
        rewritten = dumps_json(to_json(folder.read_episode_file(path)), indent=None) + "\n"
        assert rewritten == dumps_json(old, indent=None) + "\n", path.name


def test_finalize_of_an_old_run_rewrites_its_figures_unchanged(old_run):
    RunFolder(old_run).finalize()
    assert (old_run / "decisions.jsonl").read_bytes() == (OLD_RUN / "decisions.jsonl").read_bytes()
    summary = (old_run / "summary.json").read_text()
    assert summary == dumps_json(upgraded_summary(json.loads((OLD_RUN / "summary.json").read_text()))) + "\n"
    old, new = pq.read_table(OLD_RUN / "results.parquet"), pq.read_table(old_run / "results.parquet")
    # Today's columns (names, order, arrow types, nullability): the old ones, two null counts and a flag.
    assert RESULTS_SCHEMA.equals(new.schema)
    assert new.drop_columns(list(UNCOUNTED | UNFLAGGED)).equals(old)
    assert all(new.column(name).null_count == new.num_rows for name in UNCOUNTED)
    assert not any(new.column("vlm_error").to_pylist())


def test_score_report_and_compare_read_an_old_run(old_run):
    runner = CliRunner()
    scored = runner.invoke(main, ["score", str(old_run), "--json"])
    assert scored.exit_code == 0, scored.output
    assert json.loads(scored.output) == upgraded_summary(json.loads((OLD_RUN / "summary.json").read_text()))
    reported = runner.invoke(main, ["report", str(old_run)])
    assert reported.exit_code == 0, reported.output
    assert (old_run / "report.html").read_text().count('<section class="subtask"') == 3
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
    upgraded = [{**row, **UNCOUNTED, **UNFLAGGED} for row in rows(OLD_RUN, "tiny0-e0")]
    assert rows(old_run, "tiny0-e0") == upgraded
