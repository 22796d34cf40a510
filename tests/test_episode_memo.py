"""The episode memo: a re-run whose replies, templates, configuration and code are those of a run before reads
each episode back instead of replaying it, with results identical to the replay's; a changed reply, a
changed template or a cache that is refreshed or switched off replays it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner
from eval_fakes import make_result
from test_replay_cache import SMALL, decisions_bytes, results_bytes

from msgnav_replay.cli import main
from msgnav_replay.config import MSGNavConfig
from msgnav_replay.eval import DecisionRecord, EpisodeRecord, SubtaskResult
from msgnav_replay.replay._episode_memo import RUN_ONLY_VLM_KEYS, as_read_from_cache, memo_config
from msgnav_replay.vlm import CachedReply, open_reply_store

TEMPLATES = Path(__file__).resolve().parents[1] / "prompts"


def run(dataset: Path, out: Path, cache: Path, *extra: str) -> Path:
    args = ["eval", str(dataset), "--model", "local/oracle", "--out", str(out), "--cache-dir", str(cache)]
    result = CliRunner().invoke(main, [*args, "--quiet", *SMALL, *extra])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def cold(tmp_path_factory) -> tuple[Path, Path, Path]:
    """The tiny dataset, a cold run of it and the reply cache that run filled."""
    root = tmp_path_factory.mktemp("memo")
    dataset = write_tiny_dataset(root / "ds")
    return dataset, run(dataset, root / "cold", root / "cache"), root / "cache"


def copy_cache(cache: Path, to: Path) -> Path:
    shutil.copytree(cache, to)
    return to


def test_a_warm_rerun_reads_every_episode_back_with_the_replays_results(cold, replays, tmp_path):
    dataset, _, cache = cold
    cache = copy_cache(cache, tmp_path / "cache")
    replayed = run(dataset, tmp_path / "replayed", cache, "--set", "replay_cache=false")
    assert sorted(replays) == ["tiny0-e0", "tiny0-e1"]
    read_back = run(dataset, tmp_path / "read-back", cache)
    assert sorted(replays) == ["tiny0-e0", "tiny0-e1"]  # no episode replayed again
    # both answered wholly from the cache: every field the same but wall-clock times
    assert results_bytes(read_back) == results_bytes(replayed)
    assert decisions_bytes(read_back) == decisions_bytes(replayed)
    images = sorted(p.name for p in (replayed / "images").iterdir())
    assert images and sorted(p.name for p in (read_back / "images").iterdir()) == images


def test_a_changed_reply_replays_its_episode(cold, replays, tmp_path):
    dataset, cold_run, cache = cold
    cache = copy_cache(cache, tmp_path / "cache")
    decision = json.loads((cold_run / "decisions.jsonl").read_text().splitlines()[0])
    store = open_reply_store(cache)
    reply = CachedReply.from_json(store.get(decision["cache_keys"][0]))
    changed = CachedReply(**{**reply.__dict__, "text": reply.text + " "})  # read the same, digest differs
    store.set(decision["cache_keys"][0], changed.to_json())
    store.close()
    rerun = run(dataset, tmp_path / "rerun", cache)
    assert replays == [decision["episode_id"]]  # the other episode was read back
    first = json.loads((rerun / "decisions.jsonl").read_text().splitlines()[0])
    assert first["raw_reply"] == reply.text + " "


def test_a_changed_template_replays_every_episode(cold, replays, tmp_path):
    dataset, _, cache = cold
    prompts = shutil.copytree(TEMPLATES, tmp_path / "prompts", ignore=shutil.ignore_patterns("variants"))
    verify = prompts / "verify.j2"
    verify.write_text(verify.read_text() + "\n")
    run(dataset, tmp_path / "rerun", copy_cache(cache, tmp_path / "cache"), "--prompts", str(prompts))
    assert sorted(replays) == ["tiny0-e0", "tiny0-e1"]


@pytest.mark.parametrize("extra", [("--cache", "refresh"), ("--set", "replay_cache=false")])
def test_a_refreshed_cache_or_no_replay_cache_replays_every_episode(cold, replays, tmp_path, extra):
    dataset, _, cache = cold
    run(dataset, tmp_path / "rerun", copy_cache(cache, tmp_path / "cache"), *extra)
    assert sorted(replays) == ["tiny0-e0", "tiny0-e1"]


def test_the_key_leaves_out_only_how_replies_are_fetched():
    config = MSGNavConfig().to_dict()
    kept = memo_config(config)
    assert "replay_cache" not in kept and not set(RUN_ONLY_VLM_KEYS) & set(kept["vlm"])
    assert {k: v for k, v in config["vlm"].items() if k not in RUN_ONLY_VLM_KEYS} == kept["vlm"]
    assert {k for k in config if k != "vlm"} - {"replay_cache"} == {k for k in kept if k != "vlm"}


def test_as_read_from_cache_marks_every_call_a_cache_hit():
    def result(index: int, calls: int) -> SubtaskResult:
        # one retry: a request more than the calls
        fields = {"vlm_calls": calls, "vlm_requests": calls + 1, "cache_hits": 0, "wall_time_s": 9.0}
        return make_result("e", index, "object", 1.0, 1.0, 1.0, **fields)

    call = DecisionRecord(
        episode_id="e", subtask_index=0, step=0, station_id=0, template="verify", text="t", requests=2
    )
    record = EpisodeRecord(
        episode_id="e", scene="s", results=[result(0, 2), result(1, 0)], decisions=[call, call]
    )
    read = as_read_from_cache(record, 3.0)
    assert [(d.cache_hit, d.requests, d.latency_s) for d in read.decisions] == [(True, 0, 0.0)] * 2
    # subtask 0: 2 calls -> 2 hits; subtask 1: none; 3.0 s shared by 2 subtasks -> 1.5 s each
    assert [(r.vlm_requests, r.cache_hits, r.wall_time_s) for r in read.results] == [(0, 2, 1.5), (0, 0, 1.5)]
    assert record.results[0].vlm_requests == 3  # the record itself is left as it was
