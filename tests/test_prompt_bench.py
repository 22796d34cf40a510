"""``prompts bench``: a run records each call's variables, provider context and ground truth, so one template
is re-asked over a reference run's calls without replaying navigation and scored against that ground truth,
paired with the run's own answers."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.eval import CallTruth, DecisionRecord, RunFolder
from msgnav_replay.reasoning import (
    QuestionContext,
    TargetDecision,
    question_context_from_json,
    question_context_to_json,
)
from msgnav_replay.reasoning._context import OracleTruth
from msgnav_replay.replay._bench import answered_copy, call_correct, paired_difference
from msgnav_replay.templates import BUNDLED_TEMPLATES_DIR

DETECT_SMALL = ["--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2"]
DETECT_SMALL += ["--set", "graph.min_points=2"]


def cli(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def semantic_run(tmp_path_factory) -> Path:
    """local/semantic on the tiny dataset: 2 episodes, 5 find_target calls."""
    root = tmp_path_factory.mktemp("bench")
    dataset = write_tiny_dataset(root / "ds")
    run = root / "run"
    result = cli(
        "eval", str(dataset), "--out", str(run), "--cache-dir", str(root / "cache"), "--quiet", *DETECT_SMALL
    )
    assert result.exit_code == 0, result.output
    return run


def decisions(run: Path, template: str) -> list[dict]:
    """The run's calls of ``template`` as JSON, each with its variables and provider context read back
    from the run's ``contexts/``."""
    folder = RunFolder(run)
    calls = [folder.with_context(d) for d in folder.decisions() if d.template == template]
    return [json.loads(c.model_dump_json()) for c in calls]


def bench(run: Path, *args: str) -> dict:
    cache = run.parent / "cache"
    result = cli("prompts", "bench", str(run), "--json", "--cache-dir", str(cache), *args)
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def test_a_run_records_what_re_renders_and_scores_each_call(semantic_run):
    calls = decisions(semantic_run, "find_target")
    assert calls and all(set(c["variables"]) >= {"goal", "objects", "views"} for c in calls)
    assert all(c["truth"] is not None and c["provider_context"] is not None for c in calls)
    verify = decisions(semantic_run, "verify")
    assert verify and all(c["truth"]["candidate_id"] is not None for c in verify)
    checked = cli("prompts", "check", "--run", str(semantic_run))
    assert checked.exit_code == 0, checked.output


def test_the_run_own_templates_replay_from_the_cache_with_the_run_scores(semantic_run):
    figures = bench(semantic_run, "--template", "find_target")
    reference, again = figures["reference"], figures["bench"]
    assert again["requests"] == 0 and again["cache_hits"] == again["calls"] == 5
    # The 5 calls (decisions.jsonl): named target 0 (a target), named 0 (target 1 shown), continue with
    # no target shown, continue twice with target 1 shown. precision = 1 hit / 2 named = 0.5; recall =
    # 1 / 4 calls showing a target = 0.25; accuracy = (1 + 0 + 1 + 0 + 0) / 5 = 0.4.
    assert (reference["precision"], reference["recall"], reference["accuracy"]) == (0.5, 0.25, 0.4)
    for key in ("precision", "recall", "accuracy", "tokens_in", "tokens_out", "invalid_answers"):
        assert again[key] == reference[key], key
    assert figures["paired"]["delta"] == 0.0 and figures["paired"]["ci95"] == [0.0, 0.0]


def test_verify_confusion_is_recomputed_from_the_recorded_ground_truth(semantic_run):
    figures = bench(semantic_run, "--template", "verify")
    expected = {"tp": 0, "fp": 0, "tn": 0, "fn": 0}
    for call in decisions(semantic_run, "verify"):
        is_target = call["truth"]["candidate_id"] in call["truth"]["target_object_ids"]
        yes = bool(call["decision"])
        expected[("t" if yes == is_target else "f") + ("p" if yes else "n")] += 1
    assert figures["reference"]["confusion"] == figures["bench"]["confusion"] == expected


def test_a_variant_is_rendered_from_the_recorded_variables_and_asked_anew(semantic_run):
    figures = bench(
        semantic_run,
        "--template",
        "find_target",
        "--prompts",
        str(BUNDLED_TEMPLATES_DIR / "variants" / "no-object-list"),
    )
    assert figures["bench"]["requests"] == 5 and figures["bench"]["cache_hits"] == 0
    assert figures["bench"]["tokens_in"] < figures["reference"]["tokens_in"]  # the list is not sent


def test_an_older_run_without_recorded_variables_is_refused(tmp_path):
    old = Path(__file__).parent / "data" / "run-a0189cf"
    result = CliRunner().invoke(main, ["prompts", "bench", str(old), "--template", "find_target"])
    assert result.exit_code == 2
    assert "without their variables and ground truth" in result.output


def record(template: str, variables: dict, truth: CallTruth, decision=None) -> DecisionRecord:
    return DecisionRecord(
        episode_id="e",
        subtask_index=0,
        step=0,
        station_id=0,
        template=template,
        text="",
        decision=decision,
        valid=True,
        variables=variables,
        truth=truth,
    )


def answer(decision) -> SimpleNamespace:
    """What ``answered_copy`` reads of a VLMAnswer."""
    return SimpleNamespace(decision=decision, valid=True, invalid_count=0, repair_count=0)


def test_a_new_answer_is_scored_with_the_ground_truth_it_changes():
    # KSS: object 1's neighbour 2 is the target, so answering [1] keeps it (key objects {1, 2}); [3] does not
    objects = [{"id": 1, "neighbors": [2]}, {"id": 2, "neighbors": [1]}, {"id": 3, "neighbors": []}]
    kss = record("kss_select", {"objects": objects}, CallTruth(target_object_ids=[2], key_object_ids=[3]))
    assert call_correct(kss) == 0.0  # as recorded: the key subgraph of object 3
    assert call_correct(answered_copy(kss, answer([1]))) == 1.0
    assert answered_copy(kss, answer([1])).truth.key_object_ids == [1, 2]
    # find_target: target 2 shown; naming 2 is right, naming 1 or continuing is wrong
    truth = CallTruth(target_object_ids=[2], shown_object_ids=[1, 2], candidate_id=1)
    find = record("find_target", {}, truth, {"kind": "object", "object_id": 1})
    named_two = answered_copy(find, answer(TargetDecision("object", object_id=2)))
    assert (call_correct(find), call_correct(named_two)) == (0.0, 1.0)
    assert call_correct(answered_copy(find, answer(TargetDecision("continue")))) == 0.0
    # verify: a non-target candidate answered Yes is wrong (a false positive), No is right
    verify = record("verify", {}, CallTruth(target_object_ids=[2], candidate_id=5), True)
    assert call_correct(verify) == 0.0 and call_correct(answered_copy(verify, answer(False))) == 1.0


def test_paired_difference_over_episodes():
    # episode a: (1 - 0) and (1 - 1); episode b: (0 - 1): delta = (1 + 0 - 1) / 3 = 0; one better, one worse
    paired = paired_difference(["a", "a", "b"], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0])
    assert (paired.delta, paired.calls, paired.episodes, paired.better, paired.worse) == (0.0, 3, 2, 1, 1)
    # an episode resample holds a alone (+1/2), b alone (-1) or both (0): the interval spans [-1, 0.5]
    assert paired.ci95 == (-1.0, 0.5)
    unscored = paired_difference(["a"], [None], [1.0])
    assert unscored.delta is None and unscored.calls == 0


def test_question_context_round_trips_through_json():
    truth = OracleTruth(
        target_object_ids=(5,),
        target_category="chair",
        frontier_goal_distances={11: 2.0, 12: math.inf},
        target_frame_ids=(4,),
        beside_target_object_ids=(6,),
        target_viewpoint_distances={5: 0.5},
    )
    context = QuestionContext(
        image_boxes={2: {5: (0.1, 0.2, 0.3, 0.4)}},
        image_frame_ids={2: 4},
        object_neighbors={5: ("sofa",)},
        vocabulary=("chair",),
        object_categories={5: "chair"},
        object_rooms={5: "kitchen"},
        frontier_categories={3: ("sofa",)},
        frontier_ids={3: 11},
        frontier_sizes={3: 40},
        ground_truth=truth,
    )
    # every field set, so a field the reader forgets fails here (its default would differ)
    for record in (context, truth):
        defaults = type(record)(
            **({"target_object_ids": (), "target_category": ""} if record is truth else {})
        )
        assert all(getattr(record, f.name) != getattr(defaults, f.name) for f in dataclasses.fields(record))
    assert question_context_from_json(json.loads(json.dumps(question_context_to_json(context)))) == context
