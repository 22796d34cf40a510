"""The M3DSG builder: overlap, association, image edges E and H, periodic merges, variants, AVU, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
from _graph_frames import ScriptedPerception, box_mask, detection, make_frame
from scipy.spatial import cKDTree

from msgnav_replay.config import GraphConfig
from msgnav_replay.graph import (
    GraphBuilder,
    GraphObject,
    point_overlap,
    point_overlap_reference,
    text_relation,
)

# A 64x64 camera, f = 100 px, looking along +z from the origin; depth 2 m gives 2 cm per pixel, so a 5 cm
# voxel
# holds 2-3 pixels per axis and the automatic lifting stride is floor(0.05 * 100 / (2 * 2)) = 1.
CONFIG = GraphConfig(merge_interval=3, min_detections=1, dbscan_min_points=3, min_points=3)


def flat_depth(value: float = 2.0) -> np.ndarray:
    return np.full((64, 64), value, dtype=np.float32)


def test_point_overlap_of_two_known_point_sets():
    # P: four points on the x axis at 0, 1, 2, 3 m; Q: points at 0.03 and 2.1 m. With radius 0.05 m only
    # P[0] (0.03 away) has a neighbour; P[2] is 0.1 away. Overlap = 1/4.
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=np.float32)
    other = np.array([[0.03, 0, 0], [2.1, 0, 0]], dtype=np.float32)
    assert point_overlap(points, cKDTree(other), 0.05) == 0.25
    assert point_overlap_reference(points, other, 0.05) == 0.25
    # With radius 0.1 m P[2] counts too (distance exactly 0.1): 2/4.
    assert point_overlap(points, cKDTree(other), 0.1) == 0.5
    assert point_overlap_reference(points, other, 0.1) == 0.5


def test_kdtree_overlap_equals_reference_on_random_sets():
    rng = np.random.default_rng(7)
    points = rng.uniform(0, 1, size=(300, 3)).astype(np.float32)
    other = rng.uniform(0.3, 1.3, size=(200, 3)).astype(np.float32)
    assert point_overlap(points, cKDTree(other), 0.08) == point_overlap_reference(points, other, 0.08)


def scripted_three_frames() -> tuple[ScriptedPerception, list]:
    """Frame 0: chair (left part, cols 0-15) + table. Frame 1: chair (right part, cols 20-35, 8 cm gap: no
    overlap, so a new object) + table + a lamp 7.5 m deep (over theta from the others). Frame 2: the chair
    across cols 0-30 + table; it overlaps the left part most, joins object 0 and then covers object 2, which
    the periodic merge (every 3 frames) folds into object 0."""
    chair_left, chair_right, chair_wide = (
        box_mask((0, 19), (0, 15)),
        box_mask((0, 19), (20, 35)),
        box_mask((0, 19), (0, 30)),
    )
    table = box_mask((40, 59), (0, 63))
    lamp = box_mask((0, 9), (54, 63))
    script = {
        0: [detection(chair_left, "chair"), detection(table, "table")],
        1: [detection(chair_right, "chair"), detection(table, "table"), detection(lamp, "lamp")],
        2: [detection(chair_wide, "chair"), detection(table, "table")],
    }
    lamp_depth = flat_depth()
    lamp_depth[lamp] = 7.5
    frames = [make_frame(0, flat_depth()), make_frame(1, lamp_depth), make_frame(2, flat_depth())]
    return ScriptedPerception(script), frames


def test_scripted_three_frames_edges_and_h_after_a_merge():
    perception, frames = scripted_three_frames()
    builder = GraphBuilder(CONFIG, perception, ["chair", "table", "lamp"])
    assert builder.add_frame(frames[0]) == [0, 1]  # chair 0, table 1
    assert builder.add_frame(frames[1]) == [1, 2, 3]  # table 1, new chair part 2, lamp 3
    graph = builder.graph
    # Before the merge: frame 0 shows (0, 1); frame 1 shows (1, 2); the lamp is > 3.5 m from both.
    assert graph.edges == {(0, 1): {0}, (1, 2): {1}}
    assert graph.frame_pairs == {0: {(0, 1)}, 1: {(1, 2)}}
    assert builder.add_frame(frames[2]) == [0, 1]  # chair 0 (object 2 merged into it at step 3), table 1
    # After the merge: (1, 2) became (0, 1), so E[(0, 1)] = {0, 1, 2} and every frame shows only (0, 1).
    assert sorted(graph.objects) == [0, 1, 3]
    assert graph.edges == {(0, 1): {0, 1, 2}}
    assert graph.frame_pairs == {0: {(0, 1)}, 1: {(0, 1)}, 2: {(0, 1)}}
    assert graph.neighbors(0) == {1} and graph.neighbors(3) == set()
    chair = graph.objects[0]
    assert chair.num_detections == 3 and chair.frame_ids == [0, 1, 2] and chair.category == "chair"
    assert chair.boxes == {0: (0, 0, 16, 20), 1: (20, 0, 36, 20), 2: (0, 0, 31, 20)}
    assert graph.objects[1].num_detections == 3
    assert graph.check_consistency() == []


def test_association_matches_the_same_object_across_frames_and_splits_categories():
    mask = box_mask((10, 40), (10, 40))
    perception = ScriptedPerception(
        {0: [detection(mask, "sofa")], 1: [detection(mask, "sofa")], 2: [detection(mask, "bed")]}
    )
    builder = GraphBuilder(dataclasses.replace(CONFIG, merge_interval=0), perception, ["sofa", "bed"])
    ids = [builder.add_frame(make_frame(i, flat_depth())) for i in range(3)]
    # Same points, same category: overlap 1, score 1 + 1 = 2 -> object 0 twice. "bed" over the same points:
    # overlap 1, similarity 0, score 1 >= match_threshold 0.8 -> also object 0, and the vote stays "sofa"
    # (2:1).
    assert ids == [[0], [0], [0]]
    assert builder.graph.objects[0].category_votes == {"sofa": 2, "bed": 1}
    assert builder.graph.objects[0].category == "sofa"


def test_partial_overlap_with_another_category_creates_a_new_object():
    left, shifted = box_mask((10, 40), (10, 40)), box_mask((10, 40), (25, 55))
    perception = ScriptedPerception({0: [detection(left, "sofa")], 1: [detection(shifted, "bed")]})
    builder = GraphBuilder(dataclasses.replace(CONFIG, merge_interval=0), perception, ["sofa", "bed"])
    builder.add_frame(make_frame(0, flat_depth()))
    # About half the bed's points lie on the sofa: overlap ~0.5 >= 0.25 but score 0.5 + 0 < 0.8 -> new object.
    assert builder.add_frame(make_frame(1, flat_depth())) == [1]


def test_features_are_averaged_by_count_and_normalised():
    mask = box_mask((10, 40), (10, 40))
    first, second = np.array([1.0, 0.0], np.float32), np.array([0.0, 1.0], np.float32)
    perception = ScriptedPerception(
        {
            0: [detection(mask, "sofa", first)],
            1: [detection(mask, "sofa", first)],
            2: [detection(mask, "sofa", second)],
        }
    )
    builder = GraphBuilder(dataclasses.replace(CONFIG, merge_interval=0), perception, ["sofa"])
    for i in range(3):
        builder.add_frame(make_frame(i, flat_depth()))
    # (2 * (1, 0) + 1 * (0, 1)) / 3 = (2/3, 1/3), normalised: (2, 1) / sqrt(5).
    np.testing.assert_allclose(builder.graph.objects[0].feature, np.array([2, 1]) / np.sqrt(5), atol=1e-6)


def test_rarely_seen_objects_are_removed_with_their_edges():
    chair, table = box_mask((0, 19), (0, 15)), box_mask((40, 59), (0, 63))
    script = {0: [detection(chair, "chair"), detection(table, "table")], 1: [detection(table, "table")]}
    config = dataclasses.replace(CONFIG, merge_interval=2, min_detections=2)
    builder = GraphBuilder(config, ScriptedPerception(script), ["chair", "table"])
    builder.add_frame(make_frame(0, flat_depth()))
    assert builder.graph.edges == {(0, 1): {0}}
    builder.add_frame(make_frame(1, flat_depth()))
    # Step 2 runs the clean-up: the chair (1 detection, first seen at step 1, age 1) is kept until old enough.
    assert sorted(builder.graph.objects) == [0, 1]
    builder.add_frame(make_frame(2, flat_depth()))
    builder.add_frame(make_frame(3, flat_depth()))
    # Step 4: the chair is 3 steps old with 1 detection -> removed, and with it E[(0, 1)] and H[0].
    assert sorted(builder.graph.objects) == [1]
    assert builder.graph.edges == {} and builder.graph.frame_pairs == {}
    assert builder.graph.check_consistency() == []


def test_node_only_variant_has_no_edges_and_text_variant_has_relations():
    perception, frames = scripted_three_frames()
    node_only = GraphBuilder(dataclasses.replace(CONFIG, variant="node-only"), perception, ["chair", "table"])
    for frame in frames:
        node_only.add_frame(frame)
    assert (
        len(node_only.graph.objects) == 2 and node_only.graph.edges == {} and node_only.graph.relations == {}
    )

    perception, frames = scripted_three_frames()
    text = GraphBuilder(dataclasses.replace(CONFIG, variant="text"), perception, ["chair", "table"])
    for frame in frames:
        text.add_frame(frame)
    # Both objects lie in the plane z = 2 m, so their x-z footprints have no area (no "on"/"under"), and the
    # footprints touch in x (the chair's x range is inside the table's): gap 0 <= 0.5 -> "next to".
    assert text.graph.edges == {} and list(text.graph.relations) == [(0, 1)]
    assert text.graph.relations[(0, 1)] == (0, "next to", 1)
    assert text.graph.neighbors(1) == {0}


def test_redetect_adds_the_category_and_joins_new_objects_to_the_frame_edges():
    chair, table = box_mask((0, 19), (0, 15)), box_mask((40, 59), (0, 63))
    perception = ScriptedPerception({0: [detection(chair, "chair"), detection(table, "table")]})
    builder = GraphBuilder(CONFIG, perception, ["chair"])
    frame = make_frame(0, flat_depth())
    assert builder.add_frame(frame) == [0]  # the table is invisible: not in the vocabulary
    assert builder.redetect(frame, ["table"]) == [1]
    assert builder.graph.vocabulary == ["chair", "table"]
    assert builder.graph.edges == {(0, 1): {0}} and builder.graph.frame_pairs == {0: {(0, 1)}}
    assert builder.graph.objects[0].num_detections == 1  # the chair was not counted twice
    assert builder.redetect(frame, ["chair"]) == [0] and builder.graph.objects[0].num_detections == 1


def test_bad_inputs_are_skipped_and_counted():
    chair = box_mask((0, 19), (0, 15))
    good = detection(chair, "chair")
    wrong_size = detection(np.ones((32, 32), dtype=bool), "chair")
    on_hole = detection(box_mask((40, 50), (40, 50)), "chair")
    perception = ScriptedPerception({i: [good] for i in range(4)} | {4: [wrong_size, on_hole, good]})
    builder = GraphBuilder(CONFIG, perception, ["chair"])
    nan_pose = np.eye(4)
    nan_pose[0, 3] = np.nan
    holed = flat_depth()
    holed[40:51, 40:51] = 0.0
    assert builder.add_frame(make_frame(0, None)) == []
    assert builder.add_frame(make_frame(1, np.zeros((64, 64), np.float32))) == []
    assert builder.add_frame(make_frame(2, flat_depth(), pose=nan_pose)) == []
    assert builder.add_frame(make_frame(4, holed)) == [0]  # only the good detection survives
    assert dict(builder.warnings) == {
        "frame without depth": 1,
        "frame with all-zero depth": 1,
        "pose with NaN or inf": 1,
        "mask size does not match the image": 1,
        "detection without valid depth": 1,
    }
    assert len(builder.graph.objects) == 1 and np.all(np.isfinite(builder.graph.objects[0].points))


def test_revisited_frame_is_not_integrated_twice():
    perception = ScriptedPerception({0: [detection(box_mask((0, 19), (0, 15)), "chair")]})
    builder = GraphBuilder(CONFIG, perception, ["chair"])
    frame = make_frame(0, flat_depth())
    assert builder.add_frame(frame) == builder.add_frame(frame) == [0]
    assert builder.graph.objects[0].num_detections == 1 and builder.graph.frame_ids == [0]


def test_reference_overlap_builds_the_same_graph():
    graphs = []
    for reference in (False, True):
        perception, frames = scripted_three_frames()
        builder = GraphBuilder(CONFIG, perception, ["chair", "table", "lamp"], reference_overlap=reference)
        for frame in frames:
            builder.add_frame(frame)
        graphs.append(builder.graph)
    assert graphs[0].edges == graphs[1].edges and sorted(graphs[0].objects) == sorted(graphs[1].objects)


def _box_object(object_id: int, low: list[float], high: list[float]) -> GraphObject:
    """An object whose points are the 8 corners of the box [low, high] (y up)."""
    corners = np.array(
        [[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])]
    )
    return GraphObject(object_id=object_id, category="thing", points=corners.astype(np.float32))


def test_text_relations_from_boxes():
    table = _box_object(0, [0, 0, 0], [1, 0.75, 1])
    cup = _box_object(1, [0.4, 0.78, 0.4], [0.5, 0.9, 0.5])  # 3 cm above the top: within contact 0.1 -> on
    lamp = _box_object(2, [0.3, 1.5, 0.3], [0.6, 1.8, 0.6])  # 0.75 m above: stacked, not touching -> under
    chair = _box_object(3, [1.2, 0, 0.2], [1.6, 0.9, 0.6])  # footprint 0.2 m to the side -> next to
    sofa = _box_object(4, [3, 0, 0], [5, 0.8, 1])  # 2 m to the side -> near
    assert text_relation(table, cup) == (1, "on", 0)
    assert text_relation(lamp, table) == (0, "under", 2)
    assert text_relation(table, chair) == (0, "next to", 3)
    assert text_relation(table, sofa) == (0, "near", 4)


def test_crop_intrinsics_back_project_like_the_full_image():
    from msgnav_replay.graph import crop_intrinsics
    from msgnav_replay.perception import backproject

    # Full-image pixel (u, v) = (30 + 3 * 4, 20 + 3 * 5) = (42, 35) is crop pixel (4, 5) at stride 3.
    full = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    crop = crop_intrinsics(100.0, 100.0, 32.0, 32.0, 30, 20, 3)
    depth = np.array([2.0])
    np.testing.assert_allclose(
        backproject(np.array([4]), np.array([5]), depth, crop, np.eye(4)),
        backproject(np.array([42]), np.array([35]), depth, full, np.eye(4)),
        atol=1e-6,
    )


def test_admission_filters_drop_background_large_boxes_and_far_detections():
    # Depth 2 m everywhere, camera at the origin: every detection's points lie about 2 m away (the median
    # over a patch near the image centre: sqrt(2^2 + small lateral offsets) ~ 2.0 m).
    small = box_mask((28, 37), (28, 37))  # 10 x 10 px = 100 / 4096 of the image
    large = box_mask((0, 47), (0, 47))  # 48 x 48 px = 2304 / 4096 = 0.5625 of the image
    frames = {0: [detection(small, "wall"), detection(small, "chair"), detection(large, "table")]}
    vocabulary = ["wall", "chair", "table"]
    kept_all = GraphBuilder(
        dataclasses.replace(CONFIG, background_categories=()), ScriptedPerception(frames), vocabulary
    )
    kept_all.add_frame(make_frame(0, flat_depth()))
    assert sorted(o.category for o in kept_all.graph.objects.values()) == ["chair", "table", "wall"]

    code_like = dataclasses.replace(CONFIG, max_box_fraction=0.5)  # walls skipped by default
    builder = GraphBuilder(code_like, ScriptedPerception(frames), vocabulary)
    builder.add_frame(make_frame(0, flat_depth()))
    assert [o.category for o in builder.graph.objects.values()] == ["chair"]
    assert builder.filtered["background category"] == 1
    assert builder.filtered["box over max_box_fraction of the image"] == 1  # 0.5625 > 0.5

    near = GraphBuilder(
        dataclasses.replace(CONFIG, inclusion_radius=1.5), ScriptedPerception(frames), vocabulary
    )
    near.add_frame(make_frame(0, flat_depth()))
    assert near.graph.objects == {}  # 2 m > 1.5 m: the chair and the table too
    assert near.filtered["beyond the inclusion radius"] == 2
    far = GraphBuilder(
        dataclasses.replace(CONFIG, inclusion_radius=2.5), ScriptedPerception(frames), vocabulary
    )
    far.add_frame(make_frame(0, flat_depth()))
    assert sorted(o.category for o in far.graph.objects.values()) == ["chair", "table"]
