"""Subtask boundaries: a replay kept between two subtasks and resumed by another run ends as the whole replay
does, holds none of its run's objects, and is found only after the same decisions. A run with a reference
whose answers agree up to a later subtask replays the episode from there, with a full replay's records."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from _openai_server import OpenAIServer, reply
from _tiny_dataset import write_tiny_dataset
from test_agreement import PROMPTS, episodes_without_clocks
from test_eval_e2e import assert_clean_exit, build_dataset, eval_args, prompt_text, run_cli, scripted_vlm

from msgnav_replay.config import MSGNavConfig, config_from_dict
from msgnav_replay.dataset import Dataset
from msgnav_replay.replay._boundaries import BoundaryStore, boundary_key, restore, snapshot
from msgnav_replay.replay._episode import Boundary, EpisodeReplay
from msgnav_replay.replay._replay_cache import ReplayCache

SAMPLE = Path(__file__).parent.parent / "datasets" / "sample"


def from_subtask(document: dict, index: int) -> dict:
    """A record's JSON cut to its subtasks from ``index`` on."""
    kept = {
        name: [x for x in document[name] if x["subtask_index"] >= index] for name in ("results", "decisions")
    }
    return {**document, **kept, "traces": [t for t in document["traces"] if t["subtask_index"] >= index]}


def oracle_config() -> MSGNavConfig:
    defaults = MSGNavConfig().to_dict()
    return config_from_dict({**defaults, "vlm": {**defaults["vlm"], "model": "local/oracle"}})


@pytest.mark.parametrize(
    "dataset_dir, episode_index, mode",
    [(None, 0, "route"), (None, 0, "explore"), (SAMPLE, 1, "route")],
    ids=["tiny-route", "tiny-explore", "sample-route"],
)
def test_a_replay_resumed_at_each_boundary_ends_as_the_whole_replay(
    tmp_path, dataset_dir, episode_index, mode
):
    dataset = Dataset(dataset_dir or write_tiny_dataset(tmp_path / "tiny"))
    episode = dataset.episodes[episode_index]
    config = oracle_config()
    kept: list[tuple[Boundary, bytes, list[tuple]]] = []

    def keep(replay, boundary, calls):
        kept.append((boundary, snapshot(replay, boundary), [(c.template, c.decision) for c in calls]))

    replay = EpisodeReplay(dataset, episode, config, mode=mode, cache=None)
    whole = replay.run(on_boundary=keep).without_clocks()
    assert [b.index for b, _, _ in kept] == list(range(1, len(episode.subtasks)))
    for boundary, blob, calls in kept:
        assert calls == [(c["template"], c["decision"]) for c in whole["decisions"]][: len(calls)]
        fresh = EpisodeReplay(dataset, episode, config, mode=mode, cache=None)
        resumed, at = restore(blob, fresh)
        assert at.index == boundary.index and at.station == boundary.station
        rest = resumed.run(start=at).without_clocks()
        assert rest == from_subtask(whole, boundary.index)


def test_a_kept_replay_holds_none_of_its_runs_objects(tmp_path):
    dataset = Dataset(write_tiny_dataset(tmp_path / "tiny"))
    episode = dataset.episodes[0]
    config = oracle_config()
    blobs, frames = [], []

    def keep(replay, boundary, calls):
        blobs.append(snapshot(replay, boundary))
        frames.append(list(replay.world.graph.frame_ids))

    first = EpisodeReplay(dataset, episode, config, mode="route", cache=None)
    first.run(on_boundary=keep)
    fresh = EpisodeReplay(Dataset(dataset.root), episode, config, mode="route", cache=None)
    resumed, _ = restore(blobs[0], fresh)
    # the resuming run's own objects, not copies of the first run's
    assert resumed.dataset is fresh.dataset and resumed.scene is fresh.scene
    assert resumed.config is fresh.config and resumed.episode is fresh.episode
    assert resumed.client is fresh.client and resumed.agent.client is fresh.client
    assert resumed.world.perception is fresh.world.perception and resumed.world.scene is fresh.scene
    assert resumed.agent._frames is fresh.agent._frames and not resumed.agent._frames
    # what the replay grew is its own: the graph as the first run's first subtask left it
    assert resumed.world.graph is not first.world.graph
    assert resumed.world.graph.frame_ids == frames[0] != first.world.graph.frame_ids
    assert resumed.agent.builder is resumed.world.builder


def test_a_boundary_is_found_only_after_the_same_decisions():
    material = {
        "config": {"kss": {"max_images": 6}},
        "mode": "route",
        "dataset_hash": "d",
        "episode_id": "e",
        "code": "c",
        "packages": {"numpy": "2.0"},
    }

    class Call:
        def __init__(self, template, decision):
            self.template, self.decision = template, decision

    calls = [Call("kss_select", [1, 2]), Call("find_target", {"kind": "object", "object_id": 1})]
    key = boundary_key(**material, decisions=calls)
    assert key == boundary_key(**material, decisions=[Call("kss_select", [1, 2]), calls[1]])
    assert key != boundary_key(**material, decisions=[Call("kss_select", [2, 1]), calls[1]])
    assert key != boundary_key(**material, decisions=calls[:1])
    assert key != boundary_key(**{**material, "mode": "explore"}, decisions=calls)


def test_a_kept_boundary_that_cannot_be_read_back_is_said_and_not_used(tmp_path, caplog):
    dataset = Dataset(write_tiny_dataset(tmp_path / "tiny"))
    episode = dataset.episodes[0]
    replay = EpisodeReplay(dataset, episode, oracle_config(), mode="route", cache=None)
    record = replay.run()
    material = {"config": {}, "mode": "route", "dataset_hash": "d", "episode_id": episode.episode_id}
    store = BoundaryStore(ReplayCache(tmp_path / "replay"), {**material, "code": "c", "packages": {}})
    before = [d for d in record.decisions if d.subtask_index < 1]
    store.keep(replay, Boundary(1, 1, np.zeros(3)), before)
    assert store.find(before, EpisodeReplay(dataset, episode, oracle_config(), mode="route", cache=None))
    store.cache.write(boundary_key(**store.material, decisions=before), b"not a kept replay")
    fresh = EpisodeReplay(dataset, episode, oracle_config(), mode="route", cache=None)
    assert store.find(before, fresh) is None
    assert "a kept subtask boundary of episode tiny0-e0 cannot be read" in caplog.text


def description_variant(folder: Path) -> Path:
    """The bundled templates, find_target's with one more sentence for description goals only."""
    shutil.copytree(PROMPTS, folder, ignore=shutil.ignore_patterns("variants", "__*"))
    template = folder / "find_target.j2"
    template.write_text(
        template.read_text() + '{% if goal.type == "description" %}\nRead it twice.\n{% endif %}'
    )
    return folder


def reads_twice(body: dict):
    """The scripted VLM, except that a prompt asking to read twice is answered "Continue Exploration"."""
    return reply("Continue Exploration") if "Read it twice." in prompt_text(body) else scripted_vlm(body)


@pytest.fixture
def starts(monkeypatch) -> list[tuple[str, int]]:
    """(episode, subtask it starts from) of each replay the runs of a test start."""
    from msgnav_replay.replay import _workers

    started: list[tuple[str, int]] = []
    replay_run = _workers.EpisodeReplay.run

    def recorded(self, **kwargs):
        start = kwargs.get("start")
        started.append((self.episode.episode_id, 0 if start is None else start.index))
        return replay_run(self, **kwargs)

    monkeypatch.setattr(_workers.EpisodeReplay, "run", recorded)
    return started


def test_a_reference_whose_answers_agree_up_to_a_subtask_is_replayed_from_there(tmp_path, starts):
    # tiny0-e0: an object goal, then a description goal, whose answers the variant changes; tiny0-e1: an
    # image goal, whose every answer agrees
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=reads_twice) as server:
        common = ("--model", "openai/scripted-vlm", "--api-base", server.base_url)
        reference = run_cli(*eval_args(dataset, tmp_path / "reference", tmp_path / "cache", *common))
        assert_clean_exit(reference, 0)
        assert sorted(starts) == [("tiny0-e0", 0), ("tiny0-e1", 0)]
        variant = ("--prompts", str(description_variant(tmp_path / "variant")))
        for name in ("resumed", "replayed"):  # each with the reference's cache folder, as a user's next run
            shutil.copytree(tmp_path / "cache", tmp_path / f"cache-{name}")
        starts.clear()
        before = server.request_count
        resumed = run_cli(
            *eval_args(dataset, tmp_path / "resumed", tmp_path / "cache-resumed", *common, *variant),
            *("--reference", str(tmp_path / "reference")),
        )
        assert_clean_exit(resumed, 0)
        asked = server.request_count - before
        assert starts == [("tiny0-e0", 1)]  # from the description subtask; tiny0-e1 read from the reference
        starts.clear()
        replayed = run_cli(
            *eval_args(dataset, tmp_path / "replayed", tmp_path / "cache-replayed", *common, *variant)
        )
        assert_clean_exit(replayed, 0)
        assert sorted(starts) == [("tiny0-e0", 0), ("tiny0-e1", 0)]
    records = episodes_without_clocks(tmp_path / "resumed")
    assert records == episodes_without_clocks(tmp_path / "replayed")
    changed = [d for d in records["tiny0-e0"]["decisions"] if "Read it twice." in d["text"]]
    assert changed and all(d["decision"]["kind"] == "continue" for d in changed)
    assert asked == sum(d["requests"] for r in records.values() for d in r["decisions"]) > 0
