"""Per-prompt diagnostics against ground truth: each rule on hand-made calls, then tiny runs with the
oracle, a server that answers no to every verification and one whose replies cannot be parsed."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest
from _openai_server import OpenAIServer, reply
from eval_fakes import make_decision
from test_eval_e2e import FAKE_KEY, MODEL, assert_clean_exit, build_dataset, eval_args, run_cli, scripted_vlm

from msgnav_replay.eval import (
    CallTruth,
    find_target_diagnostics,
    frontier_diagnostics,
    kss_diagnostics,
    template_diagnostics,
    verify_cell,
    verify_diagnostics,
)


def call(template: str, decision, truth: CallTruth | None, **fields):
    return make_decision("e0", 0, 0, json.dumps(decision), decision, template=template, truth=truth, **fields)


def test_kss_target_kept_counts_only_calls_whose_graph_held_a_target():
    calls = [
        call("kss_select", [1, 2], CallTruth(target_object_ids=[2], key_object_ids=[1, 2, 5])),  # kept
        call("kss_select", [1], CallTruth(target_object_ids=[2], key_object_ids=[1, 5])),  # lost
        call("kss_select", [3], CallTruth(target_object_ids=[4], key_object_ids=[3, 4])),  # kept
        call(
            "kss_select", [1], CallTruth(target_object_ids=[], key_object_ids=[1])
        ),  # no target: not counted
        call("kss_select", [1], None),  # no truth recorded: not counted
    ]
    # 2 kept of the 3 calls whose graph held a target
    assert kss_diagnostics(calls) == {"target_kept": pytest.approx(2 / 3), "calls_with_target": 3}


def test_find_target_precision_and_recall_by_hand():
    target = CallTruth(target_object_ids=[7], shown_object_ids=[3, 7])
    unseen = CallTruth(target_object_ids=[7], shown_object_ids=[3])
    calls = [
        call("find_target", {"kind": "object", "object_id": 7}, target),  # names the target: hit
        call("find_target", {"kind": "object", "object_id": 3}, target),  # names a non-target
        call("find_target", {"kind": "continue"}, target),  # target shown, not named: a miss
        call("find_target", {"kind": "continue"}, unseen),  # nothing to find, nothing named
        # an image answer: AVU's object (the truth's candidate) is the target, though not shown before
        call("find_target", {"kind": "image", "image_index": 2, "category": "vase"}, unseen.model_copy(
            update={"candidate_id": 7})),
    ]  # fmt: skip
    figures = find_target_diagnostics(calls)
    # named an object: calls 1, 2, 5 -> 3; named a target: 1, 5 -> precision 2/3
    # showed a target or found one: 1, 2, 3, 5 -> 4; recall 2/4
    assert figures == {"precision": pytest.approx(2 / 3), "recall": 0.5, "named_object": 3, "target_shown": 4}


def test_verify_confusion_cells():
    target, other = (
        CallTruth(target_object_ids=[7], candidate_id=7),
        CallTruth(target_object_ids=[7], candidate_id=3),
    )
    assert [
        verify_cell(t, d) for t, d in ((target, True), (other, True), (other, False), (target, False))
    ] == [
        "tp",
        "fp",
        "tn",
        "fn",
    ]
    calls = [call("verify", True, target), call("verify", False, target), call("verify", False, target)]
    assert verify_diagnostics(calls) == {"confusion": {"tp": 1, "fp": 0, "tn": 0, "fn": 2}}


def test_frontier_regret_of_the_answered_choices():
    regrets = CallTruth(frontier_regret_m={"1": 0.0, "2": 1.5, "3": 4.0})
    calls = [call("explore_frontier", 2, regrets), call("explore_frontier", 3, regrets)]
    # (1.5 + 4.0) / 2 = 2.75 m
    assert frontier_diagnostics(calls) == {"regret_m": 2.75, "choices": 2}


def test_every_template_has_its_calls_invalid_answers_and_repairs():
    calls = [
        call("verify", True, None, invalid_answers=1, repairs=1),
        call("verify", None, None, invalid_answers=2, repairs=1),
        call("find_target", {"kind": "continue"}, None, invalid_answers=0, repairs=0),
    ]
    figures = template_diagnostics(calls)
    assert set(figures) == {"kss_select", "find_target", "verify", "explore_frontier"}
    assert {k: figures["verify"][k] for k in ("calls", "invalid_answers", "repairs")} == {
        "calls": 2,
        "invalid_answers": 3,
        "repairs": 2,
    }
    assert figures["kss_select"]["calls"] == 0 and figures["find_target"]["invalid_answers"] == 0


# ------------------------------------------------------------------------------------------- tiny runs
def tiny_run(tmp_path, name: str, *extra: str) -> tuple[dict, list[dict]]:
    dataset = build_dataset(tmp_path / "ds")
    run = tmp_path / name
    assert_clean_exit(run_cli(*eval_args(dataset, run, tmp_path / f"cache-{name}", *extra)), 0)
    return json.loads((run / "summary.json").read_text()), pq.read_table(run / "results.parquet").to_pylist()


def test_oracle_names_targets_and_never_verifies_a_non_target(tmp_path):
    summary, rows = tiny_run(tmp_path, "oracle", "--model", "local/oracle")
    templates = summary["templates"]
    assert templates["find_target"]["named_object"] > 0 and templates["find_target"]["precision"] >= 0.95
    assert templates["verify"]["confusion"]["fp"] == 0 and templates["verify"]["confusion"]["tp"] > 0
    assert templates["kss_select"]["target_kept"] == 1.0
    assert all((r["failure"] is None) == r["success"] for r in rows)
    # the report lists each subtask's failure and the prompts' figures
    report = (tmp_path / "oracle" / "report.html").read_text()
    assert '<th class="t">failure</th>' in report and "target kept 100.0%" in report
    assert all(f">{r['failure']}</span></td>" in report for r in rows if r["failure"])


def test_a_model_that_rejects_every_candidate_shows_false_negatives(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)

    def says_no(body):
        answer = scripted_vlm(body)
        return reply("No") if answer.text == "Yes" else answer

    with OpenAIServer(default=says_no) as server:
        summary, rows = tiny_run(tmp_path, "no", "--model", MODEL, "--api-base", server.base_url)
    confusion = summary["templates"]["verify"]["confusion"]
    assert confusion["tp"] == 0 and confusion["fn"] > 0
    # It never stops: every subtask fails, the ones whose target it was shown as rejected targets.
    assert all(r["failure"] is not None for r in rows)
    assert summary["failures"]["rejected_target"] == confusion["fn"] and confusion["fn"] == len(rows)


def test_unparseable_replies_are_invalid_answers_not_wrong_choices(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    with OpenAIServer(default=reply("Hmm, hard to say.")) as server:
        summary, rows = tiny_run(tmp_path, "bad", "--model", MODEL, "--api-base", server.base_url)
    assert [r["failure"] for r in rows] == ["invalid_answer"] * len(rows)
    assert summary["failures"]["invalid_answer"] == len(rows) and summary["failures"]["wrong_choice"] == 0
    # every call was invalid twice (the reply and its one repair) and repaired once
    templates = summary["templates"]
    calls = sum(t["calls"] for t in templates.values())
    assert sum(t["invalid_answers"] for t in templates.values()) == 2 * calls
    assert sum(t["repairs"] for t in templates.values()) == calls
