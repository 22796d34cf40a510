"""GOAT-Bench / Habitat metrics on hand-made results (values worked out by hand in the comments)."""

from __future__ import annotations

import numpy as np
import pytest
from eval_fakes import SUCCESS_DISTANCE, make_result

from msgnav_replay.dataset import NavMap
from msgnav_replay.eval import (
    MetricError,
    SubtaskResult,
    check_geodesic_bound,
    check_path_invariants,
    check_recorded_scores,
    check_spl_not_above_sr,
    deterministic_summary,
    images_per_prompt,
    is_success,
    key_images_per_query,
    rescore,
    spl,
    summarize,
    weighted_frontier_regret,
)
from msgnav_replay.navigation import geodesic_distance, polyline_length


def test_success_is_strictly_below_the_success_distance():
    assert is_success(0.24, 0.25)
    assert not is_success(0.25, 0.25)
    assert not is_success(None, 0.25)


def test_spl_formula_and_edge_cases():
    assert spl(True, 2.0, 4.0) == 0.5  # 2 / max(2, 4)
    assert spl(True, 3.0, 2.0) == 1.0  # 3 / max(3, 2): a path shorter than L* cannot give more than 1
    assert spl(False, 2.0, 2.0) == 0.0  # S = 0
    assert spl(True, 0.0, 0.0) == 1.0  # started on a viewpoint, never moved: defined as S
    assert spl(True, 0.0, 1.5) == 0.0  # L* = 0 < L: 0 / 1.5


def hand_made_results() -> list[SubtaskResult]:
    # d (m), L*, L per subtask:
    # A object      0.10  2  4   -> S at every threshold, SPL 2/4 = 0.5
    # B object      0.30  1  1   -> fails at 0.25, succeeds from 0.35, SPL 1
    # C description 0.80  5 10   -> succeeds from 0.85, SPL 5/10 = 0.5
    # D image       None  3  0   -> error: fails everywhere
    # E image       2.00  3  3   -> fails everywhere up to 1.0
    return [
        make_result(
            "e0", 0, "object", 0.10, 2.0, 4.0, images_sent=3, vlm_calls=2, tokens_in=10, cost_usd=0.25
        ),
        make_result(
            "e0", 1, "object", 0.30, 1.0, 1.0, images_sent=5, vlm_calls=2, tokens_in=20, cost_usd=0.5
        ),
        make_result("e0", 2, "description", 0.80, 5.0, 10.0, frontier_regret_m=1.0, frontier_choices=2),
        make_result("e1", 0, "image", None, 3.0, 0.0, end_reason="error", error="VLM timeout"),
        make_result("e1", 1, "image", 2.00, 3.0, 3.0, frontier_regret_m=4.0, frontier_choices=1),
    ]


def test_summary_sr_spl_overall_and_per_goal_type():
    summary = summarize(hand_made_results(), 0.25, failed_episodes=["e1"])
    # SR = 1/5 (only A); SPL = (0.5 + 0 + 0 + 0 + 0) / 5 = 0.1
    assert summary["overall"]["sr"] == pytest.approx(0.2)
    assert summary["overall"]["spl"] == pytest.approx(0.1)
    assert summary["overall"]["subtasks"] == 5
    assert summary["overall"]["episodes"] == 2
    by_type = summary["by_goal_type"]
    # object: A, B -> SR 1/2, SPL (0.5 + 0) / 2
    assert (by_type["object"]["sr"], by_type["object"]["spl"], by_type["object"]["subtasks"]) == (
        0.5,
        0.25,
        2,
    )
    assert (by_type["description"]["sr"], by_type["description"]["subtasks"]) == (0.0, 1)
    assert (by_type["image"]["sr"], by_type["image"]["spl"], by_type["image"]["subtasks"]) == (0.0, 0.0, 2)
    assert summary["failed_episodes"] == ["e1"]
    assert summary["errors"] == 1
    assert summary["end_reasons"] == {"error": 1, "route-exhausted": 4}


def test_threshold_sweep_from_one_run():
    summary = summarize(hand_made_results(), 0.25)
    # 0.25: A; 0.35..0.75: A, B; 0.85 and 1.0: A, B, C  (of 5)
    assert summary["sr_at_threshold"] == pytest.approx(
        {
            "0.25": 0.2,
            "0.35": 0.4,
            "0.45": 0.4,
            "0.55": 0.4,
            "0.65": 0.4,
            "0.75": 0.4,
            "0.85": 0.6,
            "1.0": 0.6,
        }
    )
    # object goals alone: 0.25 -> 1/2, from 0.35 -> 2/2
    assert summary["by_goal_type"]["object"]["sr_at_threshold"]["0.25"] == 0.5
    assert summary["by_goal_type"]["object"]["sr_at_threshold"]["0.35"] == 1.0


def test_rescoring_at_a_looser_distance_recomputes_spl():
    summary = summarize(hand_made_results(), 1.0)
    # S: A, B, C; SPL = (2/4 + 1/1 + 5/10) / 5 = 2.0 / 5
    assert summary["overall"]["sr"] == pytest.approx(0.6)
    assert summary["overall"]["spl"] == pytest.approx(0.4)
    assert summary["success_distance"] == 1.0
    b = rescore(hand_made_results()[1], 1.0)
    assert (b.success, b.spl) == (True, 1.0)


def test_empty_goal_type_has_no_rates():
    summary = summarize(hand_made_results()[:2], 0.25)
    assert summary["by_goal_type"]["image"] == {
        **summary["by_goal_type"]["image"],
        "sr": None,
        "spl": None,
        "subtasks": 0,
    }


def test_vlm_totals_and_images_per_prompt():
    vlm = summarize(hand_made_results(), 0.25)["vlm"]
    # 3 + 5 images over 2 + 2 calls
    assert vlm["images_per_prompt"] == 2.0
    assert (vlm["calls"], vlm["tokens_in"], vlm["cost_usd"]) == (4, 30, 0.75)
    assert images_per_prompt(0, 0) is None


def test_key_images_per_query_counts_only_the_scene_graph_images_of_find_target_prompts():
    # Subtask A: 2 find_target prompts with 3 + 4 key images (goal images, views and the other prompts'
    # images are in images_sent, not here), one cut by the cap; B: 1 prompt with 2 key images.
    # Paper figure: (3 + 4 + 2) / (2 + 1) = 3.0 key images per query.
    a_calls = {"kss_select": 2, "find_target": 2, "verify": 1}
    b_calls = {"kss_select": 1, "find_target": 1}
    results = [
        make_result("e0", 0, "object", 0.1, 2.0, 4.0, images_sent=20, vlm_calls=5,
                    vlm_calls_by_template=a_calls, key_images=7, capped_queries=1),
        make_result("e0", 1, "object", 0.3, 1.0, 1.0, images_sent=9, vlm_calls=2,
                    vlm_calls_by_template=b_calls, key_images=2, capped_queries=0),
    ]  # fmt: skip
    summary = summarize(results, 0.25)
    assert summary["kss"] == {
        "find_target_queries": 3,
        "key_images": 9,
        "key_images_per_query": 3.0,
        "capped_queries": 1,
    }
    assert summary["vlm"]["images_per_prompt"] == 29 / 7  # every image of every prompt
    # A run recorded before the key images were counted has no such figure (not a 0).
    old = summarize(hand_made_results(), 0.25)["kss"]
    assert old["key_images"] is None and old["key_images_per_query"] is None and old["capped_queries"] is None
    assert key_images_per_query(5, 0) is None


def test_frontier_regret_is_weighted_by_choices():
    # (1.0 * 2 + 4.0 * 1) / 3 = 2.0
    assert weighted_frontier_regret(hand_made_results()) == pytest.approx(2.0)
    assert summarize(hand_made_results(), 0.25)["frontier_regret_m"] == {
        "mean": pytest.approx(2.0),
        "choices": 3,
    }
    assert weighted_frontier_regret(hand_made_results()[:2]) is None


def test_spl_above_sr_raises():
    check_spl_not_above_sr(0.5, 0.5)
    with pytest.raises(MetricError, match="SPL 0.6 exceeds SR 0.5"):
        check_spl_not_above_sr(0.5, 0.6)


def test_recorded_scores_must_match_the_formulas():
    results = hand_made_results()
    check_recorded_scores(results, 0.25)
    with pytest.raises(MetricError, match="e0#1"):
        # B at 0.30 m recorded as a success at 0.25 m
        check_recorded_scores([SubtaskResult(**{**vars(results[1]), "success": True, "spl": 1.0})], 0.25)


def test_result_validation_names_the_field():
    with pytest.raises(ValueError, match="'spl'"):
        SubtaskResult(
            episode_id="e0",
            subtask_index=0,
            goal_type="object",
            goal_category="chair",
            success=False,
            spl=0.5,
            distance_to_goal=1.0,
            path_length=1.0,
            shortest_path_length=1.0,
        )
    with pytest.raises(ValueError, match="frontier_regret_m"):
        make_result("e0", 0, "object", 0.1, 1.0, 1.0, frontier_regret_m=0.5)


def test_deterministic_summary_drops_only_timing():
    results = hand_made_results()
    slower = [SubtaskResult(**{**vars(r), "wall_time_s": 9.0}) for r in results]
    a, b = summarize(results, 0.25), summarize(slower, 0.25)
    assert a != b
    assert deterministic_summary(a) == deterministic_summary(b)
    assert set(a) - set(deterministic_summary(a)) == {"timing"}


def test_a_subtask_that_never_stopped_fails_at_every_threshold():
    # Stopped 0.1 m from the goal: success at 0.25 m. Ran out of route 0.0 m from a goal viewpoint without
    # stopping: a failure at every threshold, as Habitat requires STOP; its distance is still reported.
    stopped = make_result("e0", 0, "object", 0.1, 4.0, 5.0)
    passed_by = make_result("e0", 1, "object", 0.0, 4.0, 5.0, stopped=False)
    assert (stopped.success, passed_by.success) == (True, False)
    assert rescore(passed_by, 1.0).success is False
    summary = summarize([stopped, passed_by], 0.25)
    assert summary["overall"]["sr"] == 0.5
    assert summary["sr_at_threshold"]["1.0"] == 0.5
    assert summary["overall"]["distance_to_goal_mean"] == pytest.approx(0.05)  # (0.1 + 0.0) / 2


def test_both_success_rules_side_by_side_and_any_stop_counts_a_route_that_ends_near_the_goal():
    # A stopped 0.1 m from the goal (L* 4, L 5); B ran out of route 0.2 m from it without STOP (L* 2, L 4);
    # C ran out 0.9 m away (L* 3, L 3).
    stopped = make_result("e0", 0, "object", 0.1, 4.0, 5.0)
    ran_out_near = make_result("e0", 1, "image", 0.2, 2.0, 4.0, stopped=False)
    ran_out_far = make_result("e0", 2, "image", 0.9, 3.0, 3.0, stopped=False)
    results = [stopped, ran_out_near, ran_out_far]
    assert rescore(ran_out_near, 0.25, "any-stop").success is True
    assert rescore(ran_out_near, 0.25, "any-stop").spl == 0.5  # 2 / max(2, 4)
    by_stop = summarize(results, 0.25)
    assert by_stop["success_rule"] == "stop"
    assert by_stop["overall"]["sr"] == pytest.approx(1 / 3)  # only A
    assert by_stop["overall"]["sr_stop"] == pytest.approx(1 / 3)
    assert by_stop["overall"]["sr_any_stop"] == pytest.approx(2 / 3)  # A and B: 0.1 and 0.2 < 0.25
    assert by_stop["by_goal_type"]["image"]["sr_any_stop"] == 0.5  # B of B, C
    assert by_stop["by_goal_type"]["image"]["sr"] == 0.0
    by_any = summarize(results, 0.25, rule="any-stop", protocol="msgnav-code")
    assert (by_any["success_rule"], by_any["protocol"]) == ("any-stop", "msgnav-code")
    assert by_any["overall"]["sr"] == pytest.approx(2 / 3)
    assert by_any["overall"]["spl"] == pytest.approx((4 / 5 + 2 / 4) / 3)  # A 0.8, B 0.5, C 0
    assert by_any["sr_at_threshold"]["1.0"] == 1.0  # 0.9 < 1.0 too
    assert by_stop["sr_at_threshold"]["1.0"] == pytest.approx(1 / 3)
    with pytest.raises(MetricError, match="unknown success rule"):
        rescore(stopped, 0.25, "nearby")


def test_a_path_shorter_than_its_shortest_path_is_refused_naming_the_subtask():
    """Guards R2R's invariant on every scoring: L* <= L + d (one metric for both) held by nothing."""
    # L* = 5.0 m but the agent walked L = 3.0 m and stopped d = 1.0 m from the goal: 5 > 3 + 1.
    broken = make_result("e7", 2, "object", 1.0, 5.0, 3.0)
    with pytest.raises(MetricError, match=r"subtask e7#2: shortest path L\*=5.0 m is longer"):
        summarize([broken], SUCCESS_DISTANCE)
    check_path_invariants([make_result("e7", 2, "object", 1.0, 4.0, 3.0)])  # 4 <= 3 + 1: fine


def test_a_geodesic_shorter_than_the_straight_line_is_refused():
    # A distance of 0 m to a viewpoint 4.8 cm away (two points in one 5 cm cell of the old metric).
    with pytest.raises(MetricError, match="e0#1 distance to goal: geodesic distance 0.0 m is shorter"):
        check_geodesic_bound("subtask e0#1 distance to goal", 0.0, 0.048)
    check_geodesic_bound("subtask e0#1 distance to goal", 0.048, 0.048)


def test_spl_of_a_walk_five_percent_longer_than_optimal_is_below_one():
    """Guards the SPL bias: with L* from 8-connected cell-centre paths (9.466 m across this room) and L the
    straight moves, a walk of 9.45 m, 5 % longer than the true 9 m, scored SPL 1."""
    navmap = NavMap(np.ones((120, 160), bool), np.zeros(2), 0.05, 0.0)  # an open 8 m x 6 m room
    start, goal = np.array([0.3, 0.0, 0.4]), np.array([7.5, 0.0, 5.8])
    shortest = geodesic_distance(navmap, start, goal[None])  # sqrt(7.2^2 + 5.4^2) = 9 m
    # a detour through (4.95, 2.1): |(4.65, 1.7)| + |(2.55, 3.7)| = 4.951 + 4.494 = 9.445 m
    walk = np.array([start, [4.95, 0.0, 2.1], goal])
    length = polyline_length(navmap, walk)
    assert shortest == pytest.approx(9.0) and length == pytest.approx(9.4449, abs=1e-3)
    assert spl(True, shortest, length) == pytest.approx(9.0 / 9.4449, abs=1e-4)  # 0.953, not 1
    assert spl(True, shortest, polyline_length(navmap, np.array([start, goal]))) == pytest.approx(1.0)
