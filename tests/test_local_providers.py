"""The embedded local providers: local/oracle's answer rules and the local/semantic baseline, called directly
and through the real render -> litellm -> parse path."""

from __future__ import annotations

import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import numpy as np
import pytest
from msgnav_plugins.vlm.local_oracle import OracleProvider
from msgnav_plugins.vlm.local_semantic import (
    SemanticBaselineProvider,
    histogram_intersection,
    hsv_histogram,
    object_phrase,
)

from msgnav_replay.config import PromptConfig, VLMConfig
from msgnav_replay.reasoning import OracleTruth, QuestionContext, parse_find_target, render_question
from msgnav_replay.vlm import PromptImageInput, ProviderRequest, VLMClient

COMPRESSED = [  # 1 - 2 - 3 - 4, and 5 alone
    {"id": 1, "category": "sofa", "room": "living room", "neighbors": [2]},
    {"id": 2, "category": "table", "room": "living room", "neighbors": [1, 3]},
    {"id": 3, "category": "lamp", "room": "living room", "neighbors": [2, 4]},
    {"id": 4, "category": "tv", "room": "living room", "neighbors": [3]},
    {"id": 5, "category": "bed", "room": "bedroom", "neighbors": []},
]


def oracle(template, variables, *, context=None, **truth):
    truth.setdefault("target_object_ids", ())
    truth.setdefault("target_category", "")
    facts = {"vocabulary": ("sofa", "table", "lamp", "tv", "bed"), **(context or {})}
    question = QuestionContext(ground_truth=OracleTruth(**truth), **facts)
    return OracleProvider().complete([], ProviderRequest(template, variables, question))


def ask(provider, template, variables, **facts):
    return provider.complete([], ProviderRequest(template, variables, QuestionContext(**facts)))


def test_oracle_kss_names_the_targets_or_the_object_seen_beside_them():
    variables = {"goal": {"type": "object", "text": "lamp"}, "objects": COMPRESSED, "top_k": 4}
    assert oracle("kss_select", variables, target_object_ids=(3,)).splitlines() == ["3"]
    # Target not in the graph yet: the object seen with it in most frames (4 before 2).
    beside = oracle("kss_select", variables, beside_target_object_ids=(4, 2), target_category="vase")
    assert beside.splitlines() == ["4"]


def test_oracle_find_target_object_avu_and_continue():
    variables = {
        "goal": {"type": "object", "text": "plant"},
        "objects": [{"id": 2, "category": "table"}],
        "images": [{"index": 1, "objects": []}],
        "views": [{"index": 2, "objects": []}],
        "memory": [],
        "allow_new_category": True,
    }
    assert oracle("find_target", variables, target_object_ids=(2, 9)) == "Object 2"
    # Target not in the graph, category not in the vocabulary, and Image 2 (frame 40) shows it: AVU answer.
    avu = {"image_frame_ids": {1: 30, 2: 40}}
    assert (
        oracle("find_target", variables, target_category="plant", target_frame_ids=(40,), context=avu)
        == "Image 2, plant"
    )
    assert (
        oracle("find_target", variables, target_category="plant", target_frame_ids=(41,), context=avu)
        == "Continue Exploration"
    )
    no_avu = dict(variables, allow_new_category=False)
    assert (
        oracle("find_target", no_avu, target_category="plant", target_frame_ids=(40,), context=avu)
        == "Continue Exploration"
    )


def test_oracle_find_target_names_the_shown_target_nearest_a_goal_viewpoint():
    # Two chairs shown: chair 2 stands in a corner no viewpoint reaches (5.12 m from the nearest), chair 7 is
    # 0.4 m from one; the oracle goes to chair 7 although its id is larger, and on a tie to the smaller id.
    variables = {
        "goal": {"type": "object", "text": "chair"},
        "objects": [{"id": 2, "category": "chair"}, {"id": 7, "category": "chair"}],
        "images": [],
        "views": [],
        "memory": [],
    }
    far = {2: 5.12, 7: 0.4}
    assert oracle("find_target", variables, target_object_ids=(2, 7), target_viewpoint_distances=far) == (
        "Object 7"
    )
    tie = {2: 0.4, 7: 0.4}
    assert oracle("find_target", variables, target_object_ids=(2, 7), target_viewpoint_distances=tie) == (
        "Object 2"
    )


def test_oracle_frontier_and_verify():
    variables = {
        "goal": {"type": "object", "text": "bed"},
        "frontiers": [{"index": 1}, {"index": 2}, {"index": 3}],
        "memory": [],
    }
    # Prompt images 1..3 show frontiers 0..2; distances are keyed by Frontier.index.
    context = {"frontier_ids": {1: 0, 2: 1, 3: 2}}
    assert (
        oracle(
            "explore_frontier",
            variables,
            frontier_goal_distances={0: 4.0, 1: 1.5, 2: float("inf")},
            context=context,
        )
        == "Frontier 2"
    )
    verify = {
        "goal": {"type": "object", "text": "bed"},
        "candidate": {"id": 5, "category": "bed"},
        "views": [],
    }
    assert oracle("verify", verify, target_object_ids=(5,)) == "Yes"
    assert oracle("verify", verify, target_object_ids=(4,)) == "No"


def test_oracle_without_ground_truth_is_an_error():
    with pytest.raises(ValueError, match="no ground truth"):
        ask(OracleProvider(), "verify", {})


def test_object_phrase_and_histogram_intersection_by_hand():
    assert (
        object_phrase("sofa", "living room", ["table", "lamp", "sofa"])
        == "sofa in living room, near lamp, table"
    )
    assert object_phrase("bed", None, []) == "bed"
    red = np.zeros((4, 4, 3), np.uint8)
    red[..., 0] = 255
    half = red.copy()
    half[:, 2:] = (0, 0, 255)
    # Half of half's pixels fall in red's single bin: intersection = min(1, 0.5) = 0.5.
    assert histogram_intersection(hsv_histogram(red), hsv_histogram(half)) == pytest.approx(0.5)
    assert histogram_intersection(hsv_histogram(red), hsv_histogram(red)) == pytest.approx(1.0)


def test_semantic_kss_and_find_target_rank_by_sentence_similarity():
    provider = SemanticBaselineProvider()
    objects = [
        {"id": 1, "category": "bed", "room": "bedroom", "neighbors": [2]},
        {"id": 2, "category": "nightstand", "room": "bedroom", "neighbors": [1]},
        {"id": 3, "category": "refrigerator", "room": "kitchen", "neighbors": []},
    ]
    kss = ask(
        provider,
        "kss_select",
        {"goal": {"type": "object", "text": "fridge"}, "objects": objects, "top_k": 2},
    )
    assert kss.splitlines()[0] == "3"
    find = {
        "goal": {"type": "object", "text": "refrigerator"},
        "objects": objects[:2],
        "images": [],
        "views": [],
        "memory": [],
        "allow_new_category": True,
    }
    assert ask(provider, "find_target", find) == "Continue Exploration"
    find["objects"] = objects
    assert ask(provider, "find_target", find) == "Object 3"
    # A rejected choice in the memory is not chosen again.
    find["memory"] = [
        {"step": 0, "decision": "Object 3 (refrigerator)", "outcome": "rejected by verification"}
    ]
    assert ask(provider, "find_target", find) == "Continue Exploration"


def test_semantic_description_goal_uses_its_own_threshold():
    # The described towel scores about 0.61 against "towel in bathroom" (see the threshold's docstring):
    # below the 0.7 category-goal bar, above the 0.5 description bar; the sink in the same room stays below.
    objects = [
        {"id": 1, "category": "towel", "room": "bathroom", "neighbors": []},
        {"id": 2, "category": "toilet", "room": "bathroom", "neighbors": []},
    ]
    find = {
        "goal": {
            "type": "description",
            "text": "the red towel in the bathroom, next to the sink and the mirror",
        },
        "objects": objects,
        "images": [],
        "views": [],
        "memory": [],
        "allow_new_category": True,
    }
    assert ask(SemanticBaselineProvider(), "find_target", find) == "Object 1"
    strict = SemanticBaselineProvider(description_threshold=0.7)
    assert ask(strict, "find_target", find) == "Continue Exploration"


def test_semantic_frontier_follows_the_categories_seen_in_each_frontier_image():
    variables = {
        "goal": {"type": "object", "text": "toilet"},
        "frontiers": [{"index": 1}, {"index": 2}],
        "memory": [],
    }
    seen = {1: ("sofa", "tv"), 2: ("sink", "toilet")}
    assert (
        ask(SemanticBaselineProvider(), "explore_frontier", variables, frontier_categories=seen)
        == "Frontier 2"
    )


def test_semantic_verify_needs_the_candidate_in_a_view():
    variables = {
        "goal": {"type": "object", "text": "bed"},
        "candidate": {"id": 4, "category": "bed"},
        "views": [{"index": 1}],
    }
    provider = SemanticBaselineProvider()
    assert ask(provider, "verify", variables, image_boxes={1: {4: (0, 0, 1, 1)}}) == "Yes"
    assert ask(provider, "verify", variables, image_boxes={1: {7: (0, 0, 1, 1)}}) == "No"


def test_semantic_verify_without_a_named_candidate_judges_the_detections_in_the_views():
    # Prompt 4 does not say which object the agent went to: the baseline scores every detection the views
    # show, by its label, and cannot single out the candidate.
    variables = {"goal": {"type": "object", "text": "bed"}, "candidate": None, "views": [{"index": 1}]}
    provider = SemanticBaselineProvider()
    boxes = {1: {4: (0, 0, 0.5, 1), 7: (0.5, 0, 1, 1)}}
    shown = {"image_boxes": boxes, "object_categories": {4: "lamp", 7: "bed"}}
    assert ask(provider, "verify", variables, **shown) == "Yes"
    no_bed = {"image_boxes": boxes, "object_categories": {4: "lamp", 7: "chair"}}
    assert ask(provider, "verify", variables, **no_bed) == "No"


def test_oracle_verify_without_a_named_candidate_says_yes_when_a_view_shows_a_target():
    variables = {"goal": {"type": "object", "text": "bed"}, "candidate": None, "views": [{"index": 1}]}
    boxes = {"image_boxes": {1: {4: (0, 0, 1, 1)}}}
    assert oracle("verify", variables, context=boxes, target_object_ids=(4,)) == "Yes"
    assert oracle("verify", variables, context=boxes, target_object_ids=(5,)) == "No"


@pytest.mark.parametrize(("goal_colour", "expected"), [((255, 0, 0), "Object 3"), ((0, 0, 255), "Object 4")])
def test_semantic_image_goal_through_the_client_matches_crops_by_colour(goal_colour, expected):
    # Image 2 holds object 3 (red, left half) and object 4 (blue, right half); the goal image is one colour.
    goal = np.zeros((64, 64, 3), np.uint8)
    goal[:] = goal_colour
    scene_image = np.zeros((64, 128, 3), np.uint8)
    scene_image[:, :64] = (255, 0, 0)
    scene_image[:, 64:] = (0, 0, 255)
    variables = {
        "goal": {"type": "image", "text": "the object shown in the goal image"},
        "objects": [
            {"id": 3, "category": "box", "room": None, "position": [0.0, 0.5, 1.0]},
            {"id": 4, "category": "box", "room": None, "position": [0.5, 0.5, 1.0]},
        ],
        "edges": [{"objects": [{"id": 3, "category": "box"}, {"id": 4, "category": "box"}], "images": [2]}],
        "images": [{"index": 2, "objects": [{"id": 3, "category": "box"}, {"id": 4, "category": "box"}]}],
        "relations": [],
        "views": [],
        "memory": [],
        "allow_new_category": True,
        "step": {"number": 1, "max": 50},
    }
    images = [PromptImageInput(goal, "goal"), PromptImageInput(scene_image, "scene")]
    prompt = render_question("find_target", variables, images, PromptConfig())
    client = VLMClient(VLMConfig(model="local/semantic", cache_policy="off"), cache=None)
    answer = client.ask(
        prompt,
        parse_find_target,
        provider_context=QuestionContext(image_boxes={2: {3: (0.0, 0.0, 0.5, 1.0), 4: (0.5, 0.0, 1.0, 1.0)}}),
    )
    assert answer.valid and answer.raw_replies == [expected]
    assert answer.decision.object_id == int(expected.split()[1]) and answer.images_sent == 2
