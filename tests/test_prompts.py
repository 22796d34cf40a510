"""Prompt templates and prompt images: strict rendering, overrides, hashes, labels, JPEG encoding."""

from __future__ import annotations

import base64
import hashlib
import json

import cv2
import numpy as np
import pytest

from msgnav_replay.config import PromptConfig
from msgnav_replay.reasoning import render_question
from msgnav_replay.vlm import (
    PromptError,
    PromptImageInput,
    available_templates,
    encode_prompt_image,
    load_template_source,
    template_hashes,
)
from msgnav_replay.vlm._templates import BUNDLED_TEMPLATES_DIR, tidy_text

OBJECT_GOAL = {"type": "object", "text": "sofa"}
IMAGE_GOAL = {"type": "image", "text": "the object shown in the goal image"}
REJECTED_MEMORY = [
    {"step": 3, "decision": "Object 5", "outcome": "rejected by verification"},
    {"step": 4, "decision": "Frontier 2", "outcome": "explored; target not seen"},
]


def solid(value: int, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.full((*shape, 3), value, np.uint8)


def shot(value: int) -> PromptImageInput:
    return PromptImageInput(solid(value), f"image of grey {value}")


def find_target_variables(**overrides):
    variables = {
        "goal": OBJECT_GOAL,
        "objects": [
            {"id": 5, "category": "sofa", "room": "living room", "position": [1.2, 0.45, -2.0]},
            {"id": 8, "category": "tv", "room": None, "position": [-0.5, 1.0, 3.25]},
        ],
        "edges": [{"objects": [{"id": 5, "category": "sofa"}, {"id": 8, "category": "tv"}], "images": [1]}],
        "images": [{"index": 1, "objects": [{"id": 5, "category": "sofa"}, {"id": 8, "category": "tv"}]}],
        "relations": [],
        "views": [{"index": 2, "objects": []}],
        "memory": [],
        "allow_new_category": True,
        "step": {"number": 3, "max": 50},
    }
    return {**variables, **overrides}


def test_bundled_templates_are_the_four_questions():
    assert available_templates(PromptConfig()) == ["explore_frontier", "find_target", "kss_select", "verify"]


def test_kss_select_lists_the_compressed_graph_and_top_k():
    variables = {
        "goal": {"type": "description", "text": "plant near the window"},
        "objects": [
            {"id": 1, "category": "chair", "room": "kitchen", "neighbors": [2, 3]},
            {"id": 2, "category": "table", "room": None, "neighbors": []},
        ],
        "relations": [],
        "top_k": 20,
    }
    prompt = render_question("kss_select", variables, [], PromptConfig())
    assert "1: chair [kitchen] -> 2, 3\n2: table -> none\n" in prompt.text
    assert 'Target: the object described as "plant near the window".' in prompt.text
    assert "for finding the target, at most 20:" in prompt.text
    assert "do not choose a neighbour of an object you already chose" in prompt.text
    assert "one id per line" in prompt.text
    assert prompt.images == []


def test_find_target_labels_each_image_with_its_objects():
    prompt = render_question("find_target", find_target_variables(), [shot(10), shot(20)], PromptConfig())
    assert (
        "Object 5: sofa at (1.20, 0.45, -2.00) [living room]\nObject 8: tv at (-0.50, 1.00, 3.25)\n"
        in prompt.text
    )
    assert "Image 1: Object 5 (sofa), Object 8 (tv)" in prompt.text
    assert "Image 2: no listed object" in prompt.text
    for form in ('"Object <id>"', '"Image <i>, <category>"', '"Continue Exploration"'):
        assert form in prompt.text
    assert "do not choose" not in prompt.text  # no memory, no CLR rule


def test_find_target_has_what_the_papers_prompt_2_has():
    # Positions (above), the relationship attribution (which image shows which pair), the warning that
    # labels and rooms may be wrong, and the step budget.
    prompt = render_question("find_target", find_target_variables(), [shot(10), shot(20)], PromptConfig())
    assert "Object 5 (sofa) - Object 8 (tv): Image 1\n" in prompt.text
    assert "may be wrong: check them against the\nimages" in prompt.text
    assert "This is step 3 of at most 50 to find it." in prompt.text
    pair = [{"id": 5, "category": "sofa"}, {"id": 8, "category": "tv"}]
    cut = find_target_variables(edges=[{"objects": pair, "images": []}], step={"number": 1, "max": None})
    prompt = render_question("find_target", cut, [shot(10), shot(20)], PromptConfig())
    assert "Object 5 (sofa) - Object 8 (tv): no image\n" in prompt.text
    assert "This is step" not in prompt.text


def test_find_target_without_avu_does_not_offer_new_categories():
    prompt = render_question(
        "find_target", find_target_variables(allow_new_category=False), [shot(1), shot(2)], PromptConfig()
    )
    assert "Image <i>, <category>" not in prompt.text


def test_clr_memory_lists_decisions_and_forbids_rejected_ones():
    prompt = render_question(
        "find_target", find_target_variables(memory=REJECTED_MEMORY), [shot(1), shot(2)], PromptConfig()
    )
    assert "Step 3: Object 5 -> rejected by verification" in prompt.text
    assert "Step 4: Frontier 2 -> explored; target not seen" in prompt.text
    forbidden = prompt.text.split("do not choose them again:\n")[1].split("\n\n")[0]
    assert forbidden == "Object 5"  # only the rejected choice, not the explored frontier


def test_explore_frontier_and_verify_render_their_answer_forms():
    frontier = render_question(
        "explore_frontier",
        {"goal": IMAGE_GOAL, "frontiers": [{"index": 2}, {"index": 3}], "memory": []},
        [shot(1), shot(2), shot(3)],
        PromptConfig(),
    )
    assert "Image 1 is the goal image" in frontier.text
    assert "Image 2: Frontier 2\nImage 3: Frontier 3\n" in frontier.text
    assert '"Frontier <i>"' in frontier.text
    verify = render_question(
        "verify",
        {
            "goal": OBJECT_GOAL,
            "candidate": {"id": 4, "category": "sofa"},
            "views": [{"index": 1}, {"index": 2}],
        },
        [shot(1), shot(2)],
        PromptConfig(),
    )
    assert "The agent went to Object 4 (sofa)." in verify.text
    assert "Image 2: observation 2 of 2" in verify.text
    assert 'Answer "Yes" or "No"' in verify.text
    unnamed = render_question(
        "verify",
        {"goal": OBJECT_GOAL, "candidate": None, "views": [{"index": 1}]},
        [shot(1)],
        PromptConfig(),
    )
    assert "Object" not in unnamed.text and "Image 1: observation 1 of 1" in unnamed.text


def test_missing_variable_is_an_error_naming_it():
    variables = {"goal": OBJECT_GOAL, "objects": [], "relations": []}
    with pytest.raises(PromptError, match=r"kss_select.*'top_k' is undefined"):
        render_question("kss_select", variables, [], PromptConfig())


def test_unknown_template_lists_the_available_ones():
    with pytest.raises(PromptError, match=r"template 'find_targte' not found.*available: explore_frontier"):
        render_question("find_targte", {}, [], PromptConfig())


@pytest.mark.parametrize(
    ("variables", "images", "message"),
    [
        (find_target_variables(), [shot(1)], r"views\[0\].index = 2 is not an image position in 1..1"),
        (find_target_variables(views=[{"index": 1, "objects": []}]), [shot(1), shot(2)], "already used"),
        (
            find_target_variables(goal=IMAGE_GOAL),
            [shot(1), shot(2)],
            r"images\[0\].index = 1 is not .* 2..2",
        ),
    ],
)
def test_image_indices_must_match_the_images(variables, images, message):
    with pytest.raises(PromptError, match=message):
        render_question("find_target", variables, images, PromptConfig())


def test_override_folder_replaces_one_template_and_its_hash_is_recorded(tmp_path):
    source = "Custom verify for {{ candidate.category }}: answer Yes or No.\n"
    (tmp_path / "verify.j2").write_text(source)
    config = PromptConfig(templates_dir=str(tmp_path))
    prompt = render_question("verify", {"candidate": {"id": 1, "category": "bed"}, "views": []}, [], config)
    assert prompt.text == "Custom verify for bed: answer Yes or No.\n"
    expected_sha = hashlib.sha256(source.encode()).hexdigest()
    assert prompt.template_sha256 == expected_sha
    assert template_hashes()["verify"] == expected_sha
    assert load_template_source("verify", config).overridden
    bundled = load_template_source("kss_select", config)  # not overridden: still the bundled one
    assert not bundled.overridden
    assert (
        bundled.sha256 == hashlib.sha256((BUNDLED_TEMPLATES_DIR / "kss_select.j2").read_bytes()).hexdigest()
    )


def test_context_is_a_json_copy_of_the_variables():
    objects = [{"id": np.int64(5), "category": "sofa", "room": None, "position": (np.float64(1.0), 0.0, 2.5)}]
    prompt = render_question(
        "find_target", find_target_variables(objects=objects), [shot(1), shot(2)], PromptConfig()
    )
    assert prompt.context["objects"] == [
        {"id": 5, "category": "sofa", "room": None, "position": [1.0, 0.0, 2.5]}
    ]
    assert json.loads(json.dumps(prompt.context)) == prompt.context


def test_tidy_text_collapses_blank_runs_and_trailing_spaces():
    assert tidy_text("a  \n\n\n\nb\n \nc\n\n") == "a\n\nb\n\nc\n"


def decode(jpeg: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)


def test_images_are_square_jpeg_data_urls_at_the_configured_size():
    image = encode_prompt_image(
        PromptImageInput(solid(128, (120, 200)), "frame 7"), PromptConfig(image_size=96)
    )
    assert decode(image.jpeg).shape == (96, 96, 3)
    assert image.sha256 == hashlib.sha256(image.jpeg).hexdigest()
    prefix = "data:image/jpeg;base64,"
    assert image.data_url.startswith(prefix)
    assert base64.b64decode(image.data_url[len(prefix) :]) == image.jpeg
    assert decode(encode_prompt_image(PromptImageInput(solid(1), "x"), PromptConfig()).jpeg).shape == (
        512,
        512,
        3,
    )


def test_image_identity_follows_the_pixels():
    config = PromptConfig()
    first = encode_prompt_image(PromptImageInput(solid(50), "a"), config)
    again = encode_prompt_image(PromptImageInput(solid(50), "b"), config)
    changed_pixels = solid(50)
    changed_pixels[10:20, 10:20] = 255
    changed = encode_prompt_image(PromptImageInput(changed_pixels, "a"), config)
    assert first.sha256 == again.sha256 and first.jpeg == again.jpeg
    assert changed.sha256 != first.sha256


def test_id_overlays_are_drawn_only_when_enabled():
    boxes = {7: (8.0, 8.0, 40.0, 40.0)}
    plain = encode_prompt_image(PromptImageInput(solid(90), "a", boxes), PromptConfig(image_size=128))
    overlaid = encode_prompt_image(
        PromptImageInput(solid(90), "a", boxes), PromptConfig(image_size=128, overlay_ids=True)
    )
    no_boxes = encode_prompt_image(PromptImageInput(solid(90), "a"), PromptConfig(image_size=128))
    assert plain.sha256 == no_boxes.sha256
    assert overlaid.sha256 != plain.sha256
    # the box edge (scaled by 128 / 64 in x, 128 / 48 in y) is drawn in the box colour, far from grey 90
    pixels = decode(overlaid.jpeg).astype(int)
    assert np.abs(pixels[60, 16] - 90).max() > 60


def test_bad_image_arrays_are_rejected_with_the_label():
    with pytest.raises(ValueError, match="prompt image 'depth 3': expected uint8"):
        encode_prompt_image(PromptImageInput(np.zeros((4, 4), np.float32), "depth 3"), PromptConfig())
