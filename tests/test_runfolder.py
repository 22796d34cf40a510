"""The run folder: atomic episode files, resume bookkeeping, the secret guard and byte-identical outputs."""

from __future__ import annotations

import gzip
import hashlib
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from eval_fakes import fake_jpeg, make_decision, make_result, make_run
from pydantic import ValidationError

from msgnav_replay.eval import (
    RESULTS_SCHEMA,
    DecisionRecord,
    EpisodeRecord,
    ExploredSnapshot,
    MetricError,
    RecordError,
    RunFolder,
    SecretError,
    SubtaskResult,
    deterministic_summary,
    deterministic_table,
    find_secrets,
    read_results_parquet,
    results_schema,
)


def two_episodes(wall_time: float = 1.0) -> dict[str, list[SubtaskResult]]:
    return {
        "s0-e1": [
            make_result(
                "s0-e1",
                0,
                "object",
                0.1,
                2.0,
                4.0,
                wall_time_s=wall_time,
                target_ids=[5],
                vlm_calls_by_template={"verify": 1, "find_target": 2},
                vlm_calls=3,
            )
        ],
        "s0-e0": [
            make_result("s0-e0", 0, "image", 0.6, 1.0, 3.0, wall_time_s=wall_time),
            make_result(
                "s0-e0",
                1,
                "description",
                None,
                1.0,
                0.0,
                end_reason="error",
                error="boom",
                wall_time_s=wall_time,
            ),
        ],
    }


def test_finalize_orders_rows_by_manifest_episode_order_then_subtask(tmp_path):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    summary = run.finalize()
    table = pq.read_table(tmp_path / "run" / "results.parquet")
    assert list(zip(table["episode_id"].to_pylist(), table["subtask_index"].to_pylist(), strict=True)) == [
        ("s0-e1", 0),
        ("s0-e0", 0),
        ("s0-e0", 1),
    ]
    assert summary["failed_episodes"] == ["s0-e0"]
    assert summary["overall"]["sr"] == pytest.approx(1 / 3)
    lines = (tmp_path / "run" / "decisions.jsonl").read_text().splitlines()
    assert [json.loads(line)["episode_id"] for line in lines] == ["s0-e1", "s0-e0", "s0-e0"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == summary


def test_results_parquet_round_trips(tmp_path):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    run.finalize()
    expected = [r for e in ["s0-e1", "s0-e0"] for r in two_episodes()[e]]
    assert read_results_parquet(tmp_path / "run" / "results.parquet") == expected


def test_identical_inputs_give_byte_identical_outputs(tmp_path):
    for name in ("a", "b"):
        make_run(tmp_path / name, episodes=two_episodes()).finalize()
    for file in ("results.parquet", "summary.json", "decisions.jsonl"):
        assert (tmp_path / "a" / file).read_bytes() == (tmp_path / "b" / file).read_bytes(), file


def test_wall_times_differ_only_in_their_own_column_and_key(tmp_path):
    make_run(tmp_path / "a", episodes=two_episodes(wall_time=1.0)).finalize()
    make_run(tmp_path / "b", episodes=two_episodes(wall_time=7.5)).finalize()
    table_a, table_b = (pq.read_table(tmp_path / n / "results.parquet") for n in "ab")
    assert not table_a.equals(table_b)
    assert deterministic_table(table_a).equals(deterministic_table(table_b))
    summary_a, summary_b = (RunFolder(tmp_path / n).read_summary() for n in "ab")
    assert summary_a["timing"] != summary_b["timing"]
    assert deterministic_summary(summary_a) == deterministic_summary(summary_b)


def test_finalize_at_another_distance_rescores_and_recorded_mismatch_raises(tmp_path):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    summary = run.finalize(success_distance=1.0)
    # 0.1 and 0.6 m succeed at 1.0 m, the error does not: SR 2/3
    assert summary["overall"]["sr"] == pytest.approx(2 / 3)
    assert pq.read_table(tmp_path / "run" / "results.parquet")["success"].to_pylist() == [True, True, False]
    bad = make_run(tmp_path / "bad", episodes=two_episodes(), success_distance=1.0)
    with pytest.raises(MetricError, match="s0-e0#0"):
        bad.finalize()  # 0.6 m recorded as a failure but the run's distance is 1.0 m


def test_completed_episodes_and_no_temp_files_left(tmp_path):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    assert run.completed_episodes() == {"s0-e0", "s0-e1"}
    assert run.completed_episodes(include_failed=False) == {"s0-e1"}
    assert sorted(p.name for p in run.episodes_dir.iterdir()) == ["s0-e0.json", "s0-e1.json"]
    (run.episodes_dir / ".s0-e2.json.abc.tmp").write_text("{half")  # a writer killed mid-write
    assert run.completed_episodes() == {"s0-e0", "s0-e1"}
    assert run.clean_temp_files() == 1


def test_episode_ids_that_are_not_file_names(tmp_path):
    run = RunFolder(tmp_path)
    episode_id = "../scene a/ep:1"
    path = run.write_episode(
        EpisodeRecord(
            episode_id=episode_id, scene="s0", results=[make_result(episode_id, 0, "object", 0.1, 1.0, 1.0)]
        )
    )
    assert path.parent == run.episodes_dir and path.name.endswith(".json") and "/" not in path.name[:-5]
    assert run.completed_episodes() == {episode_id}


_DROP = object()


def _set(path: str, value):
    """A change to an episode file's JSON: the value at a path such as ``results.0.spl`` set (or, given
    ``_DROP``, deleted)."""

    def change(raw):
        *parents, last = path.split(".")
        for part in parents:
            raw = raw[int(part)] if part.isdigit() else raw[part]
        if value is _DROP:
            del raw[last]
        else:
            raw[last] = value

    return change


@pytest.mark.parametrize(
    "change, where, message",
    [
        (_set("results.0.spl", "high"), "results[0].spl", "expected a finite number, got 'high'"),
        (_set("results.0.steps", True), "results[0].steps", "expected an integer, got True"),
        (_set("results.0.steps", 2.0), "results[0].steps", "expected an integer, got 2.0"),
        (_set("results.0.steps", -1), "results[0].steps", "must be >= 0, got -1"),
        (_set("results.0.success", 1), "results[0].success", "expected true/false, got 1"),
        (_set("results.0.episode_id", _DROP), "results[0].episode_id", "missing"),
        (_set("results.0.colour", "red"), "results[0]", "unknown field 'colour'"),
        (_set("results.0.success", False), "results[0].spl", "must be 0 when the subtask failed"),
        (
            _set("traces.0.steps.0.chosen_frontier", 5),
            "traces[0].steps[0].chosen_frontier",
            "index 5 outside the 2 frontiers offered",
        ),
        (_set("decisions.0.tokens_in", "100"), "decisions[0].tokens_in", "expected an integer, got '100'"),
    ],
)
def test_corrupt_episode_file_names_file_and_field(tmp_path, change, where, message):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    path = run.episode_path("s0-e1")
    raw = json.loads(path.read_text())
    change(raw)
    path.write_text(json.dumps(raw))
    with pytest.raises(RecordError) as error:
        run.finalize()
    assert str(error.value) == f"{path} field '{where}': {message}"


def test_non_finite_numbers_are_refused_naming_the_field(tmp_path):
    # A record refuses NaN as it is built; plain JSON (the manifest) when it is written.
    with pytest.raises(ValidationError, match="wall_time_s"):
        make_result("e", 0, "object", 0.1, 1.0, 1.0, wall_time_s=float("nan"))
    with pytest.raises(RecordError, match=r"manifest.limits\[1\]"):
        RunFolder(tmp_path).write_manifest({"limits": [1.0, float("inf")]})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "manifest, where",
    [
        ({"vlm": {"api_key": "abc123"}}, "vlm.api_key"),
        ({"headers": ["Bearer x", "sk-live-123"]}, "headers[1]"),
        ({"env": {"OPENAI_TOKEN": "t0k"}}, "env.OPENAI_TOKEN"),
        ({"db_password": "hunter2"}, "db_password"),
    ],
)
def test_manifest_refuses_secrets(tmp_path, manifest, where):
    run = RunFolder(tmp_path)
    with pytest.raises(SecretError, match=where.replace("[", r"\[").replace("]", r"\]")):
        run.write_manifest(manifest)
    assert not run.manifest_path.exists()


def test_manifest_accepts_counts_and_empty_keys_and_updates_atomically(tmp_path):
    run = RunFolder(tmp_path)
    manifest = {
        "vlm": {"api_key": None, "max_tokens": 512, "api_base": ""},
        "tokens_in": 10,
        "status": "running",
        "success_distance": 0.25,
        "token_budget": "1000",
    }
    assert find_secrets(manifest) == []
    run.write_manifest(manifest)
    run.update_manifest({"status": "done"})
    assert run.read_manifest() == {**manifest, "status": "done"}
    with pytest.raises(SecretError):
        run.update_manifest({"api_key": "sk-abc"})
    assert run.read_manifest()["status"] == "done"


def test_images_are_stored_once_by_hash(tmp_path):
    run = RunFolder(tmp_path)
    sha, data = fake_jpeg(3)
    path = run.store_image(sha, data)
    mtime = path.stat().st_mtime_ns
    assert run.store_image(sha, data) == path and path.stat().st_mtime_ns == mtime
    assert path.read_bytes() == data and run.image_path(sha) == path
    assert run.image_path("0" * 64) is None
    with pytest.raises(RecordError, match="sha256"):
        run.store_image("../../etc/passwd", data)


def test_call_contexts_are_stored_once_by_hash_and_read_back_where_needed(tmp_path):
    run = RunFolder(tmp_path)
    variables = {"goal": {"type": "object", "text": "chair"}, "objects": [{"id": 3, "category": "chair"}]}
    context = {"vocabulary": ["chair", "sofa"], "image_boxes": {"1": {"3": [0.1, 0.2, 0.3, 0.4]}}}
    call = DecisionRecord(
        episode_id="e", subtask_index=0, step=0, station_id=1, template="find_target", text="t",
        variables=variables, provider_context=context,
    )  # fmt: skip
    record = EpisodeRecord(episode_id="e", scene="s", results=[], decisions=[call, call])
    run.write_episode(record)
    written = json.loads(run.episode_path("e").read_text())["decisions"]
    assert all("variables" not in d and "provider_context" not in d for d in written)
    (stored,) = run.contexts_dir.iterdir()  # two calls with one context: one file, named by its hash
    text = gzip.decompress(stored.read_bytes())
    assert (
        stored.name
        == hashlib.sha256(text).hexdigest() + ".json.gz"
        == written[0]["context_sha256"] + ".json.gz"
    )
    (read,) = {d.model_dump_json() for d in run.read_episodes()[0].decisions}
    read = DecisionRecord.model_validate_json(read)
    assert read.variables is None and read.provider_context is None
    restored = run.with_context(read)
    assert (restored.variables, restored.provider_context) == (variables, context)
    assert run.with_context(call) is call  # inline (in memory, older runs): as it is
    first = stored.read_bytes()
    stored.unlink()
    run.write_episode(record)
    assert stored.read_bytes() == first  # no timestamp in the gzip header: the same bytes every time
    stored.unlink()
    with pytest.raises(RecordError, match="missing"):
        run.with_context(read)


def test_explored_snapshot_downsamples_by_block_maximum():
    grid = np.zeros((5, 5), dtype=np.uint8)
    grid[0, 0] = 1
    grid[4, 4] = 2
    snapshot = ExploredSnapshot.from_grid(step=3, grid=grid, origin=[1.0, -2.0], resolution=0.1, max_side=2)
    # factor ceil(5 / 2) = 3: blocks rows/cols 0-2 and 3-4 (zero-padded to 6)
    np.testing.assert_array_equal(snapshot.grid(), [[1, 0], [0, 2]])
    assert snapshot.resolution == pytest.approx(0.3) and snapshot.origin == [1.0, -2.0]


def test_results_fall_back_to_parquet_without_episode_files(tmp_path):
    run = make_run(tmp_path / "run", episodes=two_episodes())
    run.finalize()
    expected = run.results()
    for path in run.episodes_dir.iterdir():
        path.unlink()
    assert run.results() == expected
    assert [d.raw_reply for d in run.decisions()] == ["Object 1"] * 3


def test_results_schema_has_a_column_for_every_result_field():
    class Extended(SubtaskResult):
        reviewer_note: str | None = None
        retries_per_step: list[int] = []

    schema = results_schema(Extended)
    assert schema.names == [*SubtaskResult.model_fields, "reviewer_note", "retries_per_step"]
    assert schema.field("reviewer_note").type == pa.string() and schema.field("reviewer_note").nullable
    assert schema.field("retries_per_step").type == pa.list_(pa.int64())
    assert not schema.field("retries_per_step").nullable
    assert schema.remove(len(schema) - 1).remove(len(schema) - 2).equals(RESULTS_SCHEMA)


def test_results_schema_keeps_the_format_1_column_types():
    assert RESULTS_SCHEMA.field("subtask_index").type == pa.int32()  # the one override
    assert RESULTS_SCHEMA.field("vlm_calls_by_template").type == pa.map_(pa.string(), pa.int64())
    assert RESULTS_SCHEMA.field("distance_to_goal").nullable and not RESULTS_SCHEMA.field("spl").nullable


def test_a_result_field_without_an_arrow_type_is_refused():
    class Odd(SubtaskResult):
        corner: tuple[float, float] = (0.0, 0.0)

    with pytest.raises(TypeError, match="tuple"):
        results_schema(Odd)


def test_a_record_without_clocks_drops_only_the_wall_clock_fields():
    call = make_decision("e0", 0, 0, "Object 1", {"kind": "object", "object_id": 1}, latency_s=1.5)
    record = EpisodeRecord(
        episode_id="e0",
        scene="s0",
        results=[make_result("e0", 0, "object", 0.1, 1.0, 1.0, wall_time_s=12.0)],
        decisions=[call],
    )
    document = record.without_clocks()
    whole = json.loads(record.model_dump_json())
    assert "latency_s" in whole["decisions"][0] and "wall_time_s" in whole["results"][0]
    whole["decisions"][0].pop("latency_s")
    whole["results"][0].pop("wall_time_s")
    assert document == whole
    # two records that differ only in their clocks read alike
    later = record.model_copy(
        update={
            "decisions": [call.model_copy(update={"latency_s": 9.0})],
            "results": [record.results[0].model_copy(update={"wall_time_s": 1.0})],
        }
    )
    assert later.without_clocks() == document != record.model_copy(update={"scene": "s1"}).without_clocks()
