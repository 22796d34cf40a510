"""Each failure kind from a small hand-made result, the order the rule checks them in, and the counts."""

from __future__ import annotations

import pytest
from eval_fakes import SUCCESS_DISTANCE, make_result

from msgnav_replay.eval import FAILURE_KINDS, failure_counts, failure_kind, rescore


def result(**fields):
    """A failed subtask (stopped 0.6 m from the goal, > 0.25 m, unless fields say otherwise)."""
    distance = fields.pop("distance", 0.6)
    return make_result("e0", 0, "object", distance, 1.0, 2.0, **fields)


@pytest.mark.parametrize(
    ("fields", "kind"),
    [
        ({"end_reason": "error", "error": "DecisionError: step 0: kss_select call failed: 500",
          "stopped": False, "error_source": "vlm"}, "vlm_error"),
        ({"end_reason": "error", "error": "DatasetError: frames.parquet row 3", "stopped": False,
          "error_source": "replay"}, "error"),
        ({"fallbacks": 1, "stopped": False, "target_seen": True}, "invalid_answer"),
        ({"target_chosen": False}, "wrong_choice"),
        ({"target_chosen": True, "target_seen": True}, "last_mile"),
        ({"stopped": False, "target_seen": True, "rejected_targets": 2}, "rejected_target"),
        ({"stopped": False, "target_seen": False, "end_reason": "step-budget"}, "not_detected"),
        ({"stopped": False, "target_seen": True, "end_reason": "step-budget"}, "budget"),
        ({"stopped": False, "target_seen": True, "end_reason": "route-exhausted"}, "not_chosen"),
    ],
)  # fmt: skip
def test_each_failure_kind_from_a_small_record(fields, kind):
    assert kind in FAILURE_KINDS
    assert failure_kind(result(**fields)) == kind


def test_a_success_has_no_failure_and_rescoring_moves_last_mile_to_success():
    near = result(distance=0.1, target_chosen=True)
    assert near.success and failure_kind(near) is None and near.failure is None
    far = result(distance=0.6, target_chosen=True)
    assert far.failure == "last_mile"
    # At 1.0 m the same stop succeeds (0.6 < 1.0): its failure goes with the rescoring.
    assert rescore(far, 1.0).success and rescore(far, 1.0).failure is None
    assert rescore(rescore(far, 1.0), SUCCESS_DISTANCE).failure == "last_mile"


def test_vlm_problems_come_before_any_navigation_kind():
    # The agent stopped at a non-target, but a fallback decided a step: the model's answer is to blame.
    assert failure_kind(result(target_chosen=False, fallbacks=1)) == "invalid_answer"
    # A failed call ends the subtask: whatever else is recorded, it is the VLM's.
    failed = result(stopped=False, fallbacks=3, error="DecisionError: step 2: verify call failed: timeout")
    assert failure_kind(failed.model_copy(update={"error_source": "vlm"})) == "vlm_error"


def test_runs_recorded_before_error_source_classify_by_the_error_type():
    call = "DecisionError: step 0: find_target call failed: APIConnectionError: refused"
    template = "DecisionError: step 0: prompt call failed: PromptError: find_target.j2: 'goal' is undefined"
    assert failure_kind(result(stopped=False, error=call)) == "vlm_error"
    assert failure_kind(result(stopped=False, error=template)) == "error"
    assert failure_kind(result(stopped=False, error="NavGraphError: move 3 -> 7")) == "error"


def test_failure_counts_list_every_kind():
    results = [result(target_chosen=False), result(target_chosen=False), result(distance=0.1)]
    counts = failure_counts(results)
    assert set(counts) == set(FAILURE_KINDS)
    assert counts["wrong_choice"] == 2 and sum(counts.values()) == 2  # the success counts nowhere
