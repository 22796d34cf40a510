"""An episode whose answers all agree with a reference run's is read from that run's record, not replayed,
with the records a full replay writes: epoch k of ``eval --epochs`` against epoch 0, and ``eval --reference
RUN`` under a changed template. One that answers otherwise is replayed, and each of its calls is asked (and
counted) once; a reference made otherwise is said so and every episode replayed."""

from __future__ import annotations

import json
import shutil
import threading
from collections.abc import Callable
from pathlib import Path

from _openai_server import OpenAIServer, Scripted, reply
from test_eval_e2e import (
    assert_clean_exit,
    build_dataset,
    eval_args,
    prompt_text,
    run_cli,
    scripted_vlm,
    summary,
)

from msgnav_replay.eval import RunFolder
from msgnav_replay.replay._agreement import changed_templates, reference_problem

PROMPTS = Path(__file__).parent.parent / "prompts"

MODEL = "openai/scripted-vlm"


def episodes_without_clocks(run_dir: Path) -> dict[str, dict]:
    """Each episode file of a run as JSON, its wall-clock fields (a call's latency, a subtask's wall time)
    removed."""
    return {record.episode_id: record.without_clocks() for record in RunFolder(run_dir).read_episodes()}


def test_an_epoch_whose_answers_agree_is_read_from_epoch_0_with_a_full_replays_records(tmp_path, replays):
    dataset = build_dataset(tmp_path / "ds", copies=2)
    common = ("--model", "local/oracle", "--set", "replay_cache=false")
    epochs = run_cli(*eval_args(dataset, tmp_path / "epochs", tmp_path / "cache", *common, "--epochs", "2"))
    assert_clean_exit(epochs, 0)
    episode_ids = sorted(episodes_without_clocks(tmp_path / "epochs"))
    assert sorted(replays) == episode_ids  # epoch 0 only: every episode of epoch 1 agreed
    replays.clear()
    alone = run_cli(
        *eval_args(dataset, tmp_path / "alone", tmp_path / "cache2", *common, "--set", "vlm.epoch=1")
    )
    assert_clean_exit(alone, 0)
    assert sorted(replays) == episode_ids
    agreed = episodes_without_clocks(tmp_path / "epochs" / "epochs" / "1")
    assert agreed == episodes_without_clocks(tmp_path / "alone")
    first = episodes_without_clocks(tmp_path / "epochs")
    some_call = agreed[episode_ids[0]]["decisions"][0]
    assert some_call["cache_keys"] != first[episode_ids[0]]["decisions"][0]["cache_keys"]  # epoch 1's replies
    report = json.loads((tmp_path / "epochs" / "epochs.json").read_text())
    assert [e["episodes_agreeing"] for e in report["epochs"]] == [len(episode_ids)] * 2


def second_thoughts() -> Callable[[dict], Scripted]:
    """The scripted VLM, except that the first find_target prompt it is asked a second time (in a later
    epoch) it answers "Continue Exploration": one episode of that epoch changes its mind."""
    asked: set[str] = set()
    changed: list[str] = []
    lock = threading.Lock()

    def answer(body: dict):
        text = prompt_text(body)
        with lock:
            again = text in asked
            asked.add(text)
            change = again and not changed and "has the target been found" in text
            if change:
                changed.append(text)
        return reply("Continue Exploration") if change else scripted_vlm(body)

    return answer


def decisions(record) -> list[tuple]:
    return [(d.template, d.subtask_index, d.step, d.decision) for d in record.decisions]


def test_an_epoch_that_answers_otherwise_is_replayed_each_call_asked_and_counted_once(tmp_path, replays):
    dataset = build_dataset(tmp_path / "ds")  # two episodes, no prompt in common
    with OpenAIServer(default=second_thoughts()) as server:
        common = ("--model", MODEL, "--api-base", server.base_url, "--set", "replay_cache=false")
        run = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *common, "--epochs", "2"))
        assert_clean_exit(run, 0)
        requests = server.request_count
    first = {r.episode_id: r for r in RunFolder(tmp_path / "run").read_episodes()}
    second = RunFolder(tmp_path / "run" / "epochs" / "1").read_episodes()
    changed = [r.episode_id for r in second if decisions(r) != decisions(first[r.episode_id])]
    assert len(changed) == 1
    # epoch 0 replays every episode; epoch 1 only the one that changed its mind
    assert sorted(replays) == sorted([*first, *changed])
    calls = sum(len(r.decisions) for r in first.values()) + sum(len(r.decisions) for r in second)
    assert requests == calls  # no call asked twice, though epoch 1 asked some before replaying
    assert summary(tmp_path / "run" / "epochs" / "1")["vlm"]["requests"] == sum(
        len(r.decisions) for r in second
    )
    assert all(not d.cache_hit and d.requests == 1 for r in second for d in r.decisions)
    report = json.loads((tmp_path / "run" / "epochs.json").read_text())
    assert report["epochs"][1]["episodes_agreeing"] == len(first) - 1


def variant_prompts(folder: Path) -> Path:
    """The bundled templates with one more sentence in find_target's (the oracle answers as before)."""
    shutil.copytree(PROMPTS, folder, ignore=shutil.ignore_patterns("variants", "__*"))
    template = folder / "find_target.j2"
    template.write_text(template.read_text() + "\nLook twice before you answer.\n")
    return folder


def test_a_changed_template_reads_each_episode_that_agrees_from_its_reference_as_a_replay_writes_it(
    tmp_path, replays
):
    dataset = build_dataset(tmp_path / "ds", copies=2)
    common = ("--model", "local/oracle", "--set", "replay_cache=false")
    reference = run_cli(*eval_args(dataset, tmp_path / "reference", tmp_path / "cache", *common))
    assert_clean_exit(reference, 0)
    episode_ids = sorted(replays)
    replays.clear()
    variant = ("--prompts", str(variant_prompts(tmp_path / "variant")))
    for name in ("agreed", "replayed"):  # each with the reference's replies cached, as a user's next run
        shutil.copytree(tmp_path / "cache", tmp_path / f"cache-{name}")
    agreed = run_cli(
        *eval_args(dataset, tmp_path / "agreed", tmp_path / "cache-agreed", *common, *variant),
        *("--reference", str(tmp_path / "reference")),
    )
    assert_clean_exit(agreed, 0)
    assert replays == []  # the oracle answered the new find_target prompts as before: nothing replayed
    replayed = run_cli(
        *eval_args(dataset, tmp_path / "replayed", tmp_path / "cache-replayed", *common, *variant)
    )
    assert_clean_exit(replayed, 0)
    assert sorted(replays) == episode_ids
    records = episodes_without_clocks(tmp_path / "agreed")
    assert records == episodes_without_clocks(tmp_path / "replayed")
    # the new template's prompts, asked (the others read from the reference's cached replies)
    calls = [d for record in records.values() for d in record["decisions"]]
    assert all(
        d["text"].rstrip().endswith("Look twice before you answer.")
        for d in calls
        if d["template"] == "find_target"
    )
    assert {d["template"] for d in calls if not d["cache_hit"]} == {"find_target"}
    assert summary(tmp_path / "agreed")["overall"] == summary(tmp_path / "replayed")["overall"]
    read_from = RunFolder(tmp_path / "agreed").read_manifest()["reference_run"]
    assert read_from == str((tmp_path / "reference").resolve())


def test_a_reference_made_under_another_configuration_is_said_so_and_every_episode_replayed(
    tmp_path, replays, caplog
):
    dataset = build_dataset(tmp_path / "ds")
    common = ("--model", "local/oracle", "--set", "replay_cache=false")
    reference = run_cli(*eval_args(dataset, tmp_path / "reference", tmp_path / "cache", *common))
    assert_clean_exit(reference, 0)
    replays.clear()
    other = ("--set", "kss.max_images=3", "--reference", str(tmp_path / "reference"))
    run = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *common, *other))
    assert_clean_exit(run, 0)
    assert sorted(replays) == sorted(RunFolder(tmp_path / "reference").read_manifest()["episode_ids"])
    assert RunFolder(tmp_path / "run").read_manifest()["reference_run"] is None
    said = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any(
        "it was made under another configuration (kss.max_images); every episode is replayed" in m
        for m in said
    )
    # the run's own folder is not a reference (--overwrite would empty it first)
    own = run_cli(
        *eval_args(dataset, tmp_path / "run", tmp_path / "cache", *common, *other[:2]),
        "--overwrite",
        "--reference",
        str(tmp_path / "run"),
    )
    assert_clean_exit(own, 2)
    assert "is the run's own folder" in own.output


def test_a_reference_is_comparable_when_only_its_templates_folder_and_epoch_differ():
    config = {"vlm": {"model": "m", "epoch": 0, "cache_dir": "/a"}, "prompts": {"templates_dir": None}}
    reference = {
        "code_digest": "c1",
        "dataset_hash": "d1",
        "mode": "route",
        "packages": {"numpy": "2.4"},
        "config": config,
        "template_hashes": {"find_target": "f1", "verify": "v1"},
    }
    other = {"vlm": {"model": "m", "epoch": 2, "cache_dir": "/b"}, "prompts": {"templates_dir": "mine/"}}
    run = {**reference, "config": other, "template_hashes": {"find_target": "f2", "verify": "v1"}}
    assert reference_problem(reference, run) is None
    assert changed_templates(reference, run) == {"find_target"}
    model = {**other, "vlm": {**other["vlm"], "model": "n", "seed": 3}}
    assert reference_problem(reference, {**run, "config": model}) == (
        "it was made under another configuration (vlm.model, vlm.seed)"
    )
    assert reference_problem(reference, {**run, "code_digest": "c2"}) == "it was made by other code"
    assert reference_problem(reference, {**run, "packages": {"numpy": "2.5", "torch": "2"}}) == (
        "it was made with other versions of numpy, torch"
    )
    assert reference_problem({**reference, "code_digest": None}, run) == (
        "it records no code digest (made by an older msgnav-replay)"
    )
