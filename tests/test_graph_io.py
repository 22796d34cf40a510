"""Saving and loading graphs, statistics, ground-truth matching, the picture and the ``graph`` command."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _graph_frames import ScriptedPerception, box_mask, detection, make_frame
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner
from test_graph import CONFIG, flat_depth, scripted_three_frames

from msgnav_replay.cli import main
from msgnav_replay.dataset import ObjectRecord
from msgnav_replay.graph import (
    GraphBuilder,
    GraphFileError,
    GraphObject,
    SceneGraph,
    association_quality,
    count_instance_views,
    graph_statistics,
    load_graph,
    match_to_ground_truth,
    render_top_down,
    save_graph,
)


def assert_same_graph(loaded: SceneGraph, graph: SceneGraph) -> None:
    assert loaded.edges == graph.edges and loaded.frame_pairs == graph.frame_pairs
    assert loaded.relations == graph.relations and loaded.vocabulary == graph.vocabulary
    assert loaded.frame_ids == graph.frame_ids and loaded.next_object_id == graph.next_object_id
    assert sorted(loaded.objects) == sorted(graph.objects)
    for object_id, obj in graph.objects.items():
        other = loaded.objects[object_id]
        np.testing.assert_array_equal(other.points, obj.points)
        np.testing.assert_array_equal(other.center, obj.center)
        for name in (
            "category",
            "room",
            "num_detections",
            "frame_ids",
            "boxes",
            "category_votes",
            "room_votes",
            "first_step",
        ):
            assert getattr(other, name) == getattr(obj, name), name
        assert (other.feature is None) == (obj.feature is None)
    assert loaded.neighbors(0) == graph.neighbors(0)


@pytest.mark.parametrize("variant", ["m3dsg", "text"])
def test_save_load_round_trip_after_every_step(tmp_path, variant):
    perception, frames = scripted_three_frames()
    builder = GraphBuilder(
        dataclasses.replace(CONFIG, variant=variant), perception, ["chair", "table", "lamp"]
    )
    for step, frame in enumerate(frames):
        builder.add_frame(frame)
        path = save_graph(builder.graph, tmp_path / f"step{step}.parquet")
        assert_same_graph(load_graph(path), builder.graph)


def test_round_trip_keeps_features(tmp_path):
    feature = np.array([0.6, 0.8], np.float32)
    perception = ScriptedPerception({0: [detection(box_mask((0, 30), (0, 30)), "sofa", feature)]})
    builder = GraphBuilder(CONFIG, perception, ["sofa"])
    builder.add_frame(make_frame(0, flat_depth()))
    loaded = load_graph(save_graph(builder.graph, tmp_path / "g.parquet"))
    np.testing.assert_array_equal(loaded.objects[0].feature, feature)


def test_load_graph_names_the_file_when_it_is_not_a_graph(tmp_path):
    with pytest.raises(GraphFileError, match="missing.parquet"):
        load_graph(tmp_path / "missing.parquet")


def _record(instance_id: int, category: str, low: list[float], high: list[float]) -> ObjectRecord:
    low_, high_ = np.array(low, float), np.array(high, float)
    return ObjectRecord(instance_id, category, None, (low_ + high_) / 2, low_, high_)


def test_match_to_ground_truth_majority_and_smallest_box():
    bed = _record(1, "bed", [0, 0, 0], [2, 0.6, 2])
    pillow = _record(2, "pillow", [0.2, 0.6, 0.2], [0.6, 0.8, 0.5])
    graph = SceneGraph()
    # Object 0: inside the bed's box only. Object 1: inside the pillow's padded box and the bed's padded box
    # (y up to 0.65 with padding 0.05) -> the smaller box, the pillow. Object 2: 2 of 3 points outside
    # everything.
    graph.objects[0] = GraphObject(0, "bed", np.array([[1, 0.3, 1], [1.5, 0.3, 1.5]], np.float32))
    graph.objects[1] = GraphObject(1, "pillow", np.array([[0.3, 0.62, 0.3], [0.4, 0.64, 0.4]], np.float32))
    graph.objects[2] = GraphObject(2, "lamp", np.array([[1, 0.3, 1], [5, 5, 5], [6, 6, 6]], np.float32))
    assert match_to_ground_truth(graph, {1: bed, 2: pillow}) == {0: 1, 1: 2, 2: None}


def test_association_quality_counts_one_to_one_overseg_and_category():
    chair = _record(1, "chair", [0, 0, 0], [1, 1, 1])
    table = _record(2, "table", [3, 0, 0], [4, 1, 1])
    rare = _record(3, "lamp", [6, 0, 0], [7, 1, 1])
    graph = SceneGraph()
    graph.objects[0] = GraphObject(0, "chair", np.array([[0.5, 0.5, 0.5]], np.float32))
    graph.objects[1] = GraphObject(1, "table", np.array([[3.5, 0.5, 0.5]], np.float32))
    graph.objects[2] = GraphObject(2, "desk", np.array([[3.2, 0.5, 0.5]], np.float32))
    views = count_instance_views(
        [np.array([[1, 2], [0, 3]], np.uint16)] * 20 + [np.array([[1, 2]], np.uint16)], min_pixels=1
    )
    assert views == {1: 21, 2: 21, 3: 20}
    quality = association_quality(graph, {1: chair, 2: table, 3: rare}, views, min_views=21)
    # Seen: chair and table (lamp has 20 < 21 views). Chair: 1 object; table: 2 objects (one labelled desk).
    # one_to_one = 1/2; found = 2/2; overseg = 3 objects / 2 found = 1.5; category_acc = 2 right of 3.
    assert (quality.seen_instances, quality.one_to_one, quality.found, quality.overseg) == (2, 0.5, 1.0, 1.5)
    assert quality.category_acc == pytest.approx(2 / 3)


def test_statistics_and_picture_of_the_scripted_graph():
    perception, frames = scripted_three_frames()
    builder = GraphBuilder(CONFIG, perception, ["chair", "table", "lamp"])
    for frame in frames:
        builder.add_frame(frame)
    stats = graph_statistics(builder.graph)
    assert (stats["objects"], stats["edges"], stats["frames"], stats["images_per_edge_max"]) == (3, 1, 3, 3)
    picture = render_top_down(builder.graph, np.zeros((3, 3)), size_px=200)
    assert picture.dtype == np.uint8 and picture.shape[2] == 3 and (picture < 255).any()


def test_graph_command_prints_statistics_and_writes_files(tmp_path):
    root = write_tiny_dataset(tmp_path / "tiny")
    saved, picture = tmp_path / "g.parquet", tmp_path / "g.png"
    result = CliRunner().invoke(
        main,
        [
            "graph",
            str(root),
            "--scene",
            "tiny0",
            "--route",
            "tiny0-e0",
            "--json",
            "--save",
            str(saved),
            "--picture",
            str(picture),
            "--set",
            "perception.min_mask_pixels=10",
            "--set",
            "graph.min_points=1",
            "--set",
            "graph.dbscan_min_points=1",
        ],
    )
    assert result.exit_code == 0, result.output
    stats = json.loads(result.output)
    # The route visits stations 0, 1, 2 (2 views each); the chair and the table are both detected.
    assert stats["frames"] == 6 and stats["objects"] == 2
    assert len(load_graph(saved).objects) == 2 and picture.stat().st_size > 0


def test_graph_command_reports_bad_input_without_traceback(tmp_path):
    root = write_tiny_dataset(tmp_path / "tiny")
    result = CliRunner().invoke(main, ["graph", str(root), "--scene", "nope"])
    assert (
        result.exit_code != 0 and "unknown scene 'nope'" in result.output and "Traceback" not in result.output
    )
    result = CliRunner().invoke(main, ["graph", str(root), "--scene", "tiny0", "--perception", "nope"])
    assert result.exit_code != 0 and "unknown perception plugin" in result.output
