"""Where rooms come from (``perception.rooms``): recognised per frame from the detections, the dataset's
(only for a model given ground truth, unless set), or none; recorded in the manifest and the report.

The tiny dataset's two objects are a chair and a table, both in the "living room" by ground truth.
"""

from __future__ import annotations

import json
import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import numpy as np
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner
from msgnav_plugins.perception.gt import GroundTruthConfig, GroundTruthPerception

from msgnav_replay.cli import main
from msgnav_replay.config import MSGNavConfig, PerceptionConfig, load_config
from msgnav_replay.dataset import Dataset
from msgnav_replay.graph import GraphBuilder
from msgnav_replay.perception import Detection, RoomRecogniser, recognise_room, room_affinity
from msgnav_replay.replay import resolve_rooms

SMALL = ("perception.min_mask_pixels=1", "graph.min_points=1", "graph.dbscan_min_points=1")
GROUND_TRUTH_ROOM = "living room"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("rooms") / "tiny")


def detections(categories, areas=None) -> list[Detection]:
    """One detection per category with a mask of ``area`` pixels (100 each by default)."""
    areas = areas or [100] * len(categories)
    return [
        Detection(mask=np.arange(400).reshape(20, 20) < area, category=category, confidence=1.0)
        for category, area in zip(categories, areas, strict=True)
    ]


# ------------------------------------------------------------------------------------------- recogniser


def test_room_affinity_removes_the_room_bias_then_the_category_mean():
    similarity = np.array([[0.6, 0.2], [0.3, 0.5]])
    bias = np.array([0.2, 0.1])
    # shifted = [[0.4, 0.0], [0.2, 0.4]]; column means 0.3, 0.2 -> [[0.1, -0.2], [-0.1, 0.2]]
    np.testing.assert_allclose(room_affinity(similarity, bias), [[0.1, -0.2], [-0.1, 0.2]])


def test_recognise_room_weights_categories_by_mask_area_and_is_unsure_within_the_margin():
    affinity = np.array([[0.1, -0.2], [-0.1, 0.2]])
    # areas 3:1 -> scores (0.3 - 0.2) / 4 = 0.025 and (-0.3 + 0.2) / 4 = -0.025: room a leads by 0.05
    assert recognise_room(("a", "b"), affinity, np.array([3.0, 1.0]), margin=0.0) == "a"
    assert recognise_room(("a", "b"), affinity, np.array([3.0, 1.0]), margin=0.05) == "a"
    assert recognise_room(("a", "b"), affinity, np.array([3.0, 1.0]), margin=0.051) is None
    # areas 1:3 -> -0.125 and 0.125
    assert recognise_room(("a", "b"), affinity, np.array([1.0, 3.0]), margin=0.0) == "b"
    assert recognise_room(("a", "b"), np.zeros((2, 0)), np.zeros(0), margin=0.0) is None


def test_the_embedded_recogniser_names_kitchens_and_bathrooms_from_their_objects():
    recogniser = RoomRecogniser(PerceptionConfig.room_types, PerceptionConfig.room_margin)
    assert recogniser(detections(["stove", "refrigerator", "sink"])) == "kitchen"
    assert recogniser(detections(["toilet", "sink", "bathtub"])) == "bathroom"
    assert recogniser(detections(["bed", "nightstand", "wardrobe"])) == "bedroom"
    # The area decides: a large sink and a small stove -> bathroom; add a large stove -> kitchen.
    assert recogniser(detections(["sink", "stove"], [300, 20])) == "bathroom"
    assert recogniser(detections(["sink", "stove"], [100, 300])) == "kitchen"
    assert recogniser([]) is None


# ------------------------------------------------------------------------------------------- resolution


def test_the_default_is_ground_truth_for_the_oracle_only_and_an_explicit_value_is_kept():
    assert MSGNavConfig().perception.rooms is None
    assert resolve_rooms(load_config(None, ["vlm.model=local/oracle"])).perception.rooms == "ground-truth"
    assert resolve_rooms(load_config(None, ["vlm.model=local/semantic"])).perception.rooms == "observed"
    assert resolve_rooms(load_config(None, ["vlm.model=openai/gpt-4o"])).perception.rooms == "observed"
    explicit = load_config(None, ["vlm.model=local/semantic", "perception.rooms=ground-truth"])
    assert resolve_rooms(explicit).perception.rooms == "ground-truth"
    assert (
        resolve_rooms(load_config(None, ["vlm.model=local/oracle", "perception.rooms=none"])).perception.rooms
        == "none"
    )


def test_the_gt_plugin_hands_rooms_over_only_when_told_ground_truth(tiny):
    scene = Dataset(tiny).scene("tiny0")
    frame = scene.load_frame(2)  # the chair and the table
    rooms = {}
    for source in (None, "observed", "none", "ground-truth"):
        plugin = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=1, rooms=source), scene)
        rooms[source] = {d.room for d in plugin.detect(frame, ["chair", "table"])}
    assert rooms == {None: {None}, "observed": {None}, "none": {None}, "ground-truth": {GROUND_TRUTH_ROOM}}


def test_the_graph_takes_each_frames_recognised_room_and_votes_it_per_object(tiny):
    scene = Dataset(tiny).scene("tiny0")
    config = load_config(None, SMALL)

    def rooms_of(source: str) -> dict[str, str | None]:
        plugin = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=1, rooms=source), scene)
        builder = GraphBuilder(config.graph, plugin, ["chair", "table"], rooms=source)
        for frame_id in (0, 2, 4):
            builder.add_frame(scene.load_frame(frame_id))
        return {o.category: o.room for o in builder.graph.objects.values()}

    recogniser = RoomRecogniser(PerceptionConfig.room_types, PerceptionConfig.room_margin)
    plugin = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=1, rooms="observed"), scene)
    frame_rooms = [recogniser(plugin.detect(scene.load_frame(f), ["chair", "table"])) for f in (0, 2, 4)]
    observed = rooms_of("observed")
    assert set(observed.values()) <= set(frame_rooms) and GROUND_TRUTH_ROOM not in frame_rooms
    assert rooms_of("none") == {"chair": None, "table": None}
    assert rooms_of("ground-truth") == {"chair": GROUND_TRUTH_ROOM, "table": GROUND_TRUTH_ROOM}


# ------------------------------------------------------------------------------------- prompts and runs


def render(tiny, out, template: str, *settings: str):
    args = ["prompts", "render", str(tiny), "--episode", "tiny0-e0", "--station", "1"]
    args += ["--template", template, "--out", str(out)]
    for setting in (*SMALL, *settings):
        args += ["--set", setting]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return result.output, json.loads((out / "variables.json").read_text())


@pytest.mark.parametrize("template", ["kss_select", "find_target"])
def test_a_non_oracle_prompt_shows_the_recognised_rooms_or_none(tiny, tmp_path, template):
    scene = Dataset(tiny).scene("tiny0")
    recogniser = RoomRecogniser(PerceptionConfig.room_types, PerceptionConfig.room_margin)
    plugin = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=1, rooms="observed"), scene)
    recognised = {recogniser(plugin.detect(scene.load_frame(f), ["chair", "table"])) for f in (0, 1, 2, 3)}

    text, variables = render(tiny, tmp_path / "observed", template)  # local/semantic, the default model
    rooms = {o["room"] for o in variables["variables"]["objects"]}
    assert variables["rooms"] == "observed" and variables["variables"]["objects"]
    assert rooms <= recognised and GROUND_TRUTH_ROOM not in text
    assert any(room is not None for room in rooms)  # the recogniser named a room and the prompt shows it
    assert all(f"[{room}]" in text for room in rooms if room)

    text, variables = render(tiny, tmp_path / "none", template, "perception.rooms=none")
    assert {o["room"] for o in variables["variables"]["objects"]} == {None}
    assert not any(f"[{room}]" in text for room in (*PerceptionConfig.room_types, GROUND_TRUTH_ROOM))

    text, variables = render(tiny, tmp_path / "oracle", template, "vlm.model=local/oracle")
    assert variables["rooms"] == "ground-truth" and f"[{GROUND_TRUTH_ROOM}]" in text


def test_the_manifest_and_report_record_the_rooms_and_flag_ground_truth_for_a_non_oracle(tiny, tmp_path):
    def run(name: str, *settings: str) -> tuple[dict, str, str]:
        args = ["eval", str(tiny), "--out", str(tmp_path / name), "--limit", "1", "--quiet"]
        for setting in (*SMALL, *settings):
            args += ["--set", setting]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        manifest = json.loads((tmp_path / name / "manifest.json").read_text())
        return manifest, (tmp_path / name / "report.html").read_text(), result.output

    manifest, report, output = run("default")
    assert manifest["config"]["perception"]["rooms"] == "observed"
    assert manifest["rooms"] == {"source": "observed", "explicit": False, "model_sees_ground_truth": False}
    assert (
        "rooms: observed (recognised per frame from its detections; the default for local/semantic)" in report
    )
    assert "rooms: observed" in output and "WARNING" not in report

    manifest, report, output = run("leak", "perception.rooms=ground-truth")
    assert manifest["config"]["perception"]["rooms"] == "ground-truth"
    assert manifest["rooms"]["explicit"] is True and "local/semantic" in manifest["rooms"]["warning"]
    assert "WARNING: perception.rooms=ground-truth: the dataset&#39;s rooms reach local/semantic" in report
    assert "WARNING" in output

    manifest, _, _ = run("oracle", "vlm.model=local/oracle")
    assert manifest["rooms"] == {"source": "ground-truth", "explicit": False, "model_sees_ground_truth": True}


def test_a_plugin_that_recognises_rooms_names_the_frames_room_instead(tiny):
    scene = Dataset(tiny).scene("tiny0")
    config = load_config(None, SMALL)

    class RoomDetector(GroundTruthPerception):
        def recognise_room(self, frame, found):
            return f"room of frame {frame.frame_id} ({len(found)} detections)"

    plugin = RoomDetector(GroundTruthConfig(min_mask_pixels=1, rooms="observed"), scene)
    builder = GraphBuilder(config.graph, plugin, ["chair", "table"], rooms="observed")
    builder.add_frame(scene.load_frame(2))
    assert {o.room for o in builder.graph.objects.values()} == {"room of frame 2 (2 detections)"}
