"""The tolerant answer parsers on tables of real-looking VLM answers, with the expected decision."""

from __future__ import annotations

import pytest

from msgnav_replay.reasoning import (
    CONTINUE_EXPLORATION,
    TargetDecision,
    parse_find_target,
    parse_frontier,
    parse_object_ids,
    parse_yes_no,
)

KSS_CONTEXT = {
    "objects": [
        {"id": i, "category": c, "room": None, "neighbors": []}
        for i, c in [(3, "sofa"), (5, "chair"), (7, "table"), (12, "lamp"), (20, "plant")]
    ],
    "top_k": 3,
}


@pytest.mark.parametrize(
    ("answer", "expected_ids", "dropped"),
    [
        ("5\n7\n12", [5, 7, 12], ()),
        ("Object 5\nObject 12", [5, 12], ()),
        ("#5\n#7", [5, 7], ()),
        ("5.\n7.\n3.", [5, 7, 3], ()),
        ("- 5\n- 12\n* 7", [5, 12, 7], ()),
        ("5, 7, 12", [5, 7, 12], ()),
        ("Here are the 20 most relevant objects:\n1. Object 12\n2. Object 5", [12, 5], ()),
        ("```\n7\n3\n```", [7, 3], ()),
        ("**5**: chair\n**20**: plant", [5, 20], ()),
        ("5\n99\n7", [5, 7], (99,)),
        ("5\n5\n7", [5, 7], ()),
        ("3\n5\n7\n12\n20", [3, 5, 7], ()),  # more than top_k = 3: the first three
        ("5. chair\n20. plant", [5, 20], ()),
    ],
)
def test_parse_object_ids_reads_real_answers(answer, expected_ids, dropped):
    result = parse_object_ids(answer, KSS_CONTEXT)
    assert result.valid
    assert result.decision == expected_ids
    assert result.dropped_ids == dropped


@pytest.mark.parametrize("answer", ["", "I cannot tell which objects matter.", "99\n100"])
def test_parse_object_ids_falls_back_to_graph_order(answer):
    result = parse_object_ids(answer, KSS_CONTEXT)
    assert not result.valid
    assert result.decision == [3, 5, 7]  # the first top_k = 3 objects as listed
    assert "one object id per line" in result.problem


FIND_CONTEXT = {
    "objects": [
        {"id": 5, "category": "sofa", "room": "living room"},
        {"id": 8, "category": "tv", "room": None},
    ],
    "images": [
        {"index": 2, "objects": [{"id": 5, "category": "sofa"}]},
        {"index": 3, "objects": [{"id": 11, "category": "rug"}]},
    ],
    "views": [{"index": 4, "objects": []}],
    "memory": [],
    "allow_new_category": True,
}


@pytest.mark.parametrize(
    ("answer", "expected"),
    [
        ("Object 5", TargetDecision("object", object_id=5)),
        ("object 8", TargetDecision("object", object_id=8)),
        ("OBJECT #5", TargetDecision("object", object_id=5)),
        ("**Object 5**\nThe sofa in Image 2 matches the description.", TargetDecision("object", object_id=5)),
        ("```\nObject 8\n```", TargetDecision("object", object_id=8)),
        ("Answer: Object 11", TargetDecision("object", object_id=11)),  # shown in image 3
        (
            "Sure! After looking at the images carefully,\nObject 5 is the target.",
            TargetDecision("object", object_id=5),
        ),
        ("5", TargetDecision("object", object_id=5)),
        ("Image 2, potted plant", TargetDecision("image", image_index=2, category="potted plant")),
        (
            "Image 4: a Red Armchair. It is next to the window.",
            TargetDecision("image", image_index=4, category="red armchair"),
        ),
        ('image 3 - "rug"', TargetDecision("image", image_index=3, category="rug")),
        ("Image 2: Object 5 is the sofa", TargetDecision("object", object_id=5)),
        ("Continue Exploration", CONTINUE_EXPLORATION),
        ("continue exploring", CONTINUE_EXPLORATION),
        ("### Answer\nContinue Exploration\nNo sofa is visible yet.", CONTINUE_EXPLORATION),
        ("The target is not visible in the image, so: Continue Exploration", CONTINUE_EXPLORATION),
    ],
)
def test_parse_find_target_reads_real_answers(answer, expected):
    result = parse_find_target(answer, FIND_CONTEXT)
    assert result.valid, result.problem
    assert result.decision == expected


@pytest.mark.parametrize(
    ("answer", "problem_part"),
    [
        ("Object 42", "Object 42 is not one of the objects shown (ids: 5, 8, 11)"),
        ("Image 1, sofa", "Image 1 is not one of the scene images or views (images: 2, 3, 4)"),
        ("Image 9, lamp", "Image 9 is not one of the scene images or views"),
        ("I am not sure.", "no answer in the required form"),
        ("", "no answer in the required form"),
    ],
)
def test_parse_find_target_rejects_with_a_problem_and_continues(answer, problem_part):
    result = parse_find_target(answer, FIND_CONTEXT)
    assert not result.valid
    assert result.decision == CONTINUE_EXPLORATION
    assert problem_part in result.problem


def test_parse_find_target_refuses_new_categories_when_avu_is_off():
    context = {**FIND_CONTEXT, "allow_new_category": False}
    result = parse_find_target("Image 2, potted plant", context)
    assert not result.valid
    assert "new categories are not offered" in result.problem
    assert "Image <i>" not in result.problem  # the repair hint offers only what is allowed


FRONTIER_CONTEXT = {"frontiers": [{"index": 2}, {"index": 3}, {"index": 4}], "memory": []}


@pytest.mark.parametrize(
    ("answer", "expected"),
    [
        ("Frontier 3", 3),
        ("frontier #4", 4),
        ("**Frontier 2**\nIt leads towards the kitchen.", 2),
        ("I would explore Frontier 4 because it shows a hallway.", 4),
        ("Image 3", 3),
        ("3", 3),
    ],
)
def test_parse_frontier_reads_real_answers(answer, expected):
    result = parse_frontier(answer, FRONTIER_CONTEXT)
    assert result.valid
    assert result.decision == expected


@pytest.mark.parametrize(
    ("answer", "problem_part"), [("Frontier 7", "Frontier 7 is not one of"), ("hmm", "no frontier")]
)
def test_parse_frontier_falls_back_to_the_first_frontier(answer, problem_part):
    result = parse_frontier(answer, FRONTIER_CONTEXT)
    assert not result.valid
    assert result.decision == 2
    assert problem_part in result.problem


@pytest.mark.parametrize(
    ("answer", "expected"),
    [
        ("Yes", True),
        ("yes.", True),
        ("**No**", False),
        ("No, the object in the images is a chair, not a sofa.", False),
        ("Answer: Yes", True),
        ("Looking at the observations, yes, the sofa is right in front.", True),
        ("```\nNO\n```", False),
        ("There is no doubt.\nYes", True),  # a line starting with Yes/No wins over a 'no' inside prose
    ],
)
def test_parse_yes_no_reads_real_answers(answer, expected):
    result = parse_yes_no(answer, {})
    assert result.valid
    assert result.decision is expected


def test_parse_yes_no_falls_back_to_no():
    result = parse_yes_no("I cannot decide from these images.", {})
    assert not result.valid
    assert result.decision is False
    assert "Yes" in result.problem
