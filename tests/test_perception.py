"""Perception: back-projection, voxels, DBSCAN, vocabulary, registry and the gt plugin."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from _graph_frames import make_frame
from msgnav_plugins.perception.gt import (
    GroundTruthConfig,
    GroundTruthPerception,
    label_meanings,
    similar_categories,
)
from msgnav_plugins.perception.yolo_world import YoloWorldConfig

from msgnav_replay.perception import (
    PerceptionError,
    backproject,
    initial_vocabulary,
    largest_cluster,
    lift_mask,
    load_perception,
    mask_box,
    voxel_downsample,
)


def test_backproject_known_pixel_with_rotated_pose():
    # K: fx = fy = 100, cx = 50, cy = 40. Pixel (u=70, v=40) at z = 2 m:
    # camera point ((70-50)*2/100, 0, 2) = (0.4, 0, 2).
    # Pose: rotation of +90 degrees about y, R = [[0,0,1],[0,1,0],[-1,0,0]], t = (1, 2, 3):
    # R p = (2, 0, -0.4); + t = (3, 2, 2.6).
    intrinsics = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    pose[:3, 3] = [1, 2, 3]
    point = backproject(np.array([70]), np.array([40]), np.array([2.0]), intrinsics, pose)
    np.testing.assert_allclose(point, [[3.0, 2.0, 2.6]], atol=1e-6)


def test_backproject_opencv_axes_pixel_below_centre_has_positive_y():
    # v = 60 is 20 rows below cy = 40: y_cam = 20 * 1 / 100 = 0.2 (y points down), identity pose.
    intrinsics = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    point = backproject(np.array([50]), np.array([60]), np.array([1.0]), intrinsics, np.eye(4))
    np.testing.assert_allclose(point, [[0.0, 0.2, 1.0]], atol=1e-6)


def test_lift_mask_keeps_only_depth_in_range():
    depth = np.array([[0.05, 1.0], [9.0, 2.0]], dtype=np.float32)  # 0.05 < depth_min, 9 > depth_max
    mask = np.ones((2, 2), dtype=bool)
    intrinsics = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]])
    points = lift_mask(mask, depth, intrinsics, np.eye(4), depth_min=0.1, depth_max=8.0)
    # Kept: pixel (u=1, v=0, z=1) -> (1, 0, 1) and pixel (u=1, v=1, z=2) -> (2, 2, 2).
    np.testing.assert_allclose(points, [[1, 0, 1], [2, 2, 2]])


def test_voxel_downsample_averages_points_per_voxel():
    # Voxel 1 m: (0.1,0.1,0.1) and (0.3,0.5,0.9) share voxel (0,0,0) -> mean (0.2,0.3,0.5); (1.5,0,0) alone.
    points = np.array([[0.1, 0.1, 0.1], [1.5, 0.0, 0.0], [0.3, 0.5, 0.9]], dtype=np.float32)
    result = voxel_downsample(points, 1.0)
    np.testing.assert_allclose(sorted(result.tolist()), [[0.2, 0.3, 0.5], [1.5, 0.0, 0.0]], atol=1e-6)


def test_voxel_downsample_handles_negative_coordinates():
    # -0.1 and -0.9 fall in voxel -1, 0.1 in voxel 0: two voxels, not one.
    points = np.array([[-0.1, 0, 0], [-0.9, 0, 0], [0.1, 0, 0]], dtype=np.float32)
    assert len(voxel_downsample(points, 1.0)) == 2


def test_largest_cluster_drops_smaller_cluster_and_noise():
    grid = np.stack(np.meshgrid(*[np.arange(4) * 0.05] * 3, indexing="ij"), axis=-1).reshape(
        -1, 3
    )  # 64 points
    small = grid[:12] + 5.0  # 12 points 5 m away
    noise = np.array([[10.0, 10.0, 10.0]])  # isolated: DBSCAN noise
    kept = largest_cluster(np.concatenate([grid, small, noise]).astype(np.float32), eps=0.1, min_points=5)
    assert len(kept) == 64
    assert kept.max() < 1.0


def test_mask_box_is_exclusive_at_the_far_end():
    mask = np.zeros((10, 12), dtype=bool)
    mask[2:5, 3:9] = True  # rows 2..4, cols 3..8
    assert mask_box(mask) == (3, 2, 9, 5)


def test_initial_vocabulary_is_scannet200():
    vocabulary = initial_vocabulary()
    assert len(vocabulary) == 200 and len(set(vocabulary)) == 200
    assert "chair" in vocabulary and "refrigerator" in vocabulary


def test_load_perception_resolves_builtin_and_rejects_unknown_or_another_plugins_options():
    scene = SimpleNamespace(objects={})
    plugin = load_perception("gt", GroundTruthConfig(), scene)
    assert isinstance(plugin, GroundTruthPerception) and plugin.name == "gt"
    with pytest.raises(PerceptionError, match="unknown perception plugin 'nope'.*installed: gt, yolo-world"):
        load_perception("nope", GroundTruthConfig(), scene)
    with pytest.raises(PerceptionError, match="'gt' .* takes GroundTruthConfig options, got YoloWorldConfig"):
        load_perception("gt", YoloWorldConfig(plugin="yolo-world"), scene)


# ------------------------------------------------------------------------------------------------ gt plugin
def _scene(categories: dict[int, str]) -> SimpleNamespace:
    objects = {i: SimpleNamespace(category=c, room="bedroom") for i, c in categories.items()}
    return SimpleNamespace(objects=objects)


def _instance_frame(frame_id: int = 0) -> object:
    instances = np.zeros((64, 64), dtype=np.uint16)
    instances[0:20, 0:20] = 1  # 400 pixels, chair
    instances[30:50, 0:30] = 2  # 600 pixels, table
    instances[60:63, 60:63] = 3  # 9 pixels, lamp: below min_mask_pixels
    depth = np.full((64, 64), 2.0, dtype=np.float32)
    return make_frame(frame_id, depth, instances=instances)


def test_gt_plugin_reports_only_vocabulary_categories_and_drops_tiny_masks():
    plugin = GroundTruthPerception(
        GroundTruthConfig(min_mask_pixels=60, rooms="ground-truth"),
        _scene({1: "chair", 2: "table", 3: "lamp"}),
    )
    detections = plugin.detect(_instance_frame(), ["chair", "lamp"])
    assert [d.category for d in detections] == ["chair"]  # table out of vocabulary, lamp too small
    assert detections[0].mask.sum() == 400 and detections[0].room == "bedroom"
    # Adding the category makes it visible.
    assert sorted(d.category for d in plugin.detect(_instance_frame(), ["chair", "table"])) == [
        "chair",
        "table",
    ]


def test_label_meanings_take_the_most_similar_label_at_or_above_the_threshold():
    # similarity[label, category]: "fish tank" means aquarium (0.82); "toy" is closest to "rocking horse"
    # (0.66) but below 0.7; nothing names the globe.
    labels, categories = ("fish tank", "toy"), ("aquarium", "rocking horse", "globe")
    similarity = np.array([[0.82, 0.10, 0.30], [0.20, 0.66, 0.40]])
    assert label_meanings(labels, categories, similarity, 0.7) == {"aquarium": "fish tank"}
    both = {"aquarium": "fish tank", "rocking horse": "toy"}
    assert label_meanings(labels, categories, similarity, 0.6) == both


def test_gt_plugin_detects_an_added_label_by_meaning_but_never_by_an_initial_one():
    scene = _scene({1: "aquarium", 2: "table"})
    plugin = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=60), scene)
    # "fish tank" (added by AVU) means the aquarium: detected, carrying the label it was asked for.
    found = plugin.detect(_instance_frame(), ["table", "fish tank"])
    assert [d.category for d in found] == ["fish tank", "table"]
    # An unrelated added label, or an initial-vocabulary name (ScanNet-200's "water cooler"), finds nothing.
    assert [d.category for d in plugin.detect(_instance_frame(), ["table", "spyglass"])] == ["table"]
    assert [d.category for d in plugin.detect(_instance_frame(), ["table", "water cooler"])] == ["table"]
    exact_only = GroundTruthPerception(GroundTruthConfig(min_mask_pixels=60, label_similarity=None), scene)
    assert [d.category for d in exact_only.detect(_instance_frame(), ["table", "fish tank"])] == ["table"]


def test_gt_plugin_hands_over_no_instance_ids():
    plugin = GroundTruthPerception(GroundTruthConfig(), _scene({1: "chair", 2: "table"}))
    detection = plugin.detect(_instance_frame(), ["chair"])[0]
    assert set(vars(detection)) == {"mask", "category", "confidence", "feature", "room"}


def test_gt_plugin_noise_is_seeded_and_miss_rate_one_misses_everything():
    scene = _scene({1: "chair", 2: "table"})
    everything_missed = GroundTruthPerception(GroundTruthConfig(miss_rate=1.0), scene)
    assert everything_missed.detect(_instance_frame(), ["chair", "table"]) == []
    noisy = GroundTruthConfig(miss_rate=0.5, confusion_rate=0.5, seed=3)
    runs = [
        [
            (d.category, int(d.mask.sum()))
            for d in GroundTruthPerception(noisy, scene).detect(
                _instance_frame(frame_id), ["chair", "table", "armchair", "coffee table"]
            )
        ]
        for frame_id in range(20)
        for _ in range(2)
    ]
    assert runs[0::2] == runs[1::2]  # same seed, same frame -> same noise
    assert len({tuple(r) for r in runs}) > 1  # but the noise differs between frames


def test_gt_plugin_mask_morphology_changes_area_by_hand_computed_amount():
    scene = _scene({1: "chair"})
    # The 20x20 square sits in the image's top-left corner. A 3x3 dilation grows it one pixel down and right
    # only -> 21x21; a 3x3 erosion shrinks it from the bottom and right only (OpenCV pads erosion with the
    # maximum, so the image border erodes nothing) -> 19x19.
    dilated = GroundTruthPerception(GroundTruthConfig(mask_morphology_px=1), scene).detect(
        _instance_frame(), ["chair"]
    )
    eroded = GroundTruthPerception(GroundTruthConfig(mask_morphology_px=-1), scene).detect(
        _instance_frame(), ["chair"]
    )
    assert dilated[0].mask.sum() == 21 * 21
    assert eroded[0].mask.sum() == 19 * 19


def test_similar_categories_share_a_word():
    assert similar_categories("office chair", ["chair", "armchair", "office chair", "desk"]) == ["chair"]


def test_gt_plugin_observe_adds_seeded_depth_noise_and_pose_drift():
    plugin = GroundTruthPerception(
        GroundTruthConfig(depth_noise_std=0.01, pose_drift_std=0.02), _scene({1: "chair"})
    )
    frame = _instance_frame(5)
    observed, again = plugin.observe(frame), plugin.observe(frame)
    assert not np.allclose(observed.depth, frame.depth)
    np.testing.assert_array_equal(observed.depth, again.depth)
    np.testing.assert_array_equal(observed.record.pose, again.record.pose)  # drift cached per frame
    assert np.any(observed.record.pose[:3, 3] != 0) and np.array_equal(frame.record.pose, np.eye(4))


def test_largest_cluster_matches_open3d_dbscan():
    from msgnav_replay.perception import voxel_downsample as downsample
    from msgnav_replay.perception._lifting import largest_cluster_open3d

    rng = np.random.default_rng(1)
    # A 1 m x 0.6 m plane and a 0.3 m cube 2 m away, voxelised at 5 cm, plus scattered outliers.
    plane = np.stack(np.meshgrid(np.arange(0, 1, 0.01), np.arange(0, 0.6, 0.01), [0.0]), -1).reshape(-1, 3)
    cube = rng.uniform(0, 0.3, size=(3000, 3)) + [2.0, 0, 0]
    outliers = rng.uniform(-3, 3, size=(20, 3))
    points = downsample(np.concatenate([plane, cube, outliers]).astype(np.float32), 0.05)
    for eps, min_points in ((0.1, 10), (0.06, 3), (0.2, 40)):
        ours = largest_cluster(points, eps, min_points)
        reference = largest_cluster_open3d(points, eps, min_points)
        assert sorted(map(tuple, ours.tolist())) == sorted(map(tuple, reference.tolist()))


def test_connected_components_labels_by_smallest_index():
    from msgnav_replay.perception._lifting import connected_components

    # Components {0, 1, 2}, {3} (isolated), {4, 5}: labels are each component's smallest index.
    edges = np.array([[1, 2], [0, 1], [5, 4]])
    assert connected_components(edges, 6).tolist() == [0, 0, 0, 3, 4, 4]
    # A 200-node path listed backwards still ends with one label.
    path = np.stack([np.arange(199, 0, -1), np.arange(198, -1, -1)], axis=1)
    assert set(connected_components(path, 200).tolist()) == {0}
