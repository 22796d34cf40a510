"""The per-frame work's fast implementations give exactly what their literal references give, on seeded
random inputs: the column-wise reductions (numpy's own expressions), the grid-counted unique rows and voxel
down-sampling, the DBSCAN of many clouds at once, the round-by-round merges, lifting a frame's detections,
the explored map's contribution, the geodesics' sample test, the distance field, the scene's decoded-frame
cache and the ground-truth plugin's pixel counts. Each reference is the straightforward code the fast one
replaced, written out here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _graph_frames import CENTER, FOCAL, SIZE, ScriptedPerception, box_mask, detection, make_frame
from _tiny_dataset import write_tiny_dataset
from msgnav_plugins.perception.gt import instance_pixel_counts
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components as scipy_components
from scipy.sparse.csgraph import dijkstra

from msgnav_replay.config import GraphConfig, NavigationConfig
from msgnav_replay.dataset import Dataset, NavMap
from msgnav_replay.dataset import _reader as reader
from msgnav_replay.graph import GraphBuilder
from msgnav_replay.graph._association import absorb, detection_object, merge_detections
from msgnav_replay.graph._lifting import (
    LiftedDetection,
    admit,
    crop_intrinsics,
    detection_points,
    lift_box,
    lift_detections,
    median,
    pixel_box,
)
from msgnav_replay.navigation import DistanceField, ExploredMap
from msgnav_replay.navigation import _explored as explored
from msgnav_replay.navigation._any_angle import _ranks, _region
from msgnav_replay.navigation._geodesic import _grid_graph, _snap_nodes
from msgnav_replay.perception import (
    largest_clusters,
    lift_mask,
    mask_box,
    voxel_downsample,
    voxel_downsample_clouds,
    voxel_keys,
)
from msgnav_replay.perception._lifting import connected_components, dbscan_labels, unique_rows
from msgnav_replay.perception._rows import (
    column_max,
    column_min,
    column_summary,
    finite_rows,
    last_axis_all,
    last_axis_max,
    row_norms,
)

# ---------------------------------------------------------------------------------------------- references


def voxel_downsample_reference(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Sorted unique keys, then the per-voxel mean by bincount (the implementation before the grid)."""
    if len(points) == 0:
        return points.astype(np.float32).reshape(0, 3)
    keys, inverse = np.unique(voxel_keys(points, voxel_size), return_inverse=True)
    counts = np.bincount(inverse, minlength=len(keys)).astype(np.float64)
    sums = np.stack([np.bincount(inverse, weights=points[:, a], minlength=len(keys)) for a in range(3)], 1)
    return (sums / counts[:, None]).astype(np.float32)


def largest_cluster_reference(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """One cloud's DBSCAN labels on its own KD-tree, the largest cluster (ties: the lowest label)."""
    labels = dbscan_labels(points, eps, min_points)
    clustered = labels >= 0
    if not clustered.any():
        return points[:0]
    return points[labels == np.argmax(np.bincount(labels[clustered]))]


def components_reference(edges: np.ndarray, count: int) -> np.ndarray:
    """scipy's components, each named by its smallest node."""
    graph = coo_array((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(count, count))
    _, labels = scipy_components(graph, directed=False)
    smallest = np.full(labels.max() + 1, count)
    np.minimum.at(smallest, labels, np.arange(count))
    return smallest[labels]


def surface_points_reference(samples, footprint, *, spacing, max_stretch):
    """The triangle fill with a boolean selection and fresh weights per division count."""
    corners = [(slice(None, -1), slice(None, -1)), (slice(None, -1), slice(1, None))]
    corners += [(slice(1, None), slice(None, -1)), (slice(1, None), slice(1, None))]
    a, b, c, d = (samples[rows, cols].reshape(-1, 3) for rows, cols in corners)
    fa, fb, fc, fd = (footprint[rows, cols].ravel() for rows, cols in corners)
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    scale = np.concatenate([np.minimum(np.minimum(fa, fb), fd), np.minimum(np.minimum(fa, fd), fc)])
    edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    keep = np.isfinite(edges) & np.isfinite(scale) & (edges <= max_stretch * scale)
    triangles, edges = triangles[keep], edges[keep]
    points = [samples[np.isfinite(samples).all(axis=2)]]
    divisions = np.ceil(edges / spacing - 1e-9).astype(np.int64)
    for k in np.unique(divisions[divisions > 1]):
        group = triangles[divisions == k]
        i, j = np.nonzero(np.add.outer(np.arange(k + 1), np.arange(k + 1)) <= k)
        weights = np.stack([1.0 - (i + j) / k, i / k, j / k], axis=1)
        points.append(np.matmul(weights, group).reshape(-1, 3))
    return np.concatenate(points)


def merge_reference(graph, lifted, targets, *, frame_id, step, config) -> list[int]:
    """One detection at a time: a new object, or a throw-away object absorbed into the target."""
    ids = []
    for item, target in zip(lifted, targets, strict=True):
        if target is None:
            incoming = detection_object(item, graph.next_object_id, frame_id, step)
            graph.objects[graph.new_object_id()] = incoming
            ids.append(incoming.object_id)
        else:
            source = detection_object(item, -1, frame_id, step)
            absorb(
                graph.objects[target],
                source,
                voxel_size=config.voxel_size,
                max_points=config.max_object_points,
            )
            ids.append(target)
    return ids


def any_sample_blocked_reference(region, starts, ends, counts) -> np.ndarray:
    """The evenly spaced inner points as [M, 2] rows, tested row-wise."""
    owner = np.repeat(np.arange(len(starts)), counts)
    fraction = (_ranks(counts) + 1.0) / (counts[owner] + 1.0)
    points = starts[owner] + fraction[:, None] * (ends[owner] - starts[owner])
    inner = (np.abs(points - np.round(points)) > 1e-9).all(axis=1)
    outside = ~region._navigable(np.floor(points[:, ::-1]).astype(np.int64))
    blocked = np.zeros(len(starts), dtype=bool)
    blocked[owner[inner & outside]] = True
    return blocked


def random_clouds(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Clouds of a few blobs each (some empty, some touching another cloud), float32."""
    clouds = []
    for _ in range(count):
        size = int(rng.choice([0, 1, 5, 40, 300]))
        centre = rng.normal(size=3) * 0.5
        cloud = centre + rng.normal(size=(size, 3)) * rng.uniform(0.02, 0.3)
        clouds.append(cloud.astype(np.float32))
    return clouds


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


# ------------------------------------------------------------------------------------------------- tests


def test_column_reductions_equal_numpys_expressions():
    rng = np.random.default_rng(11)
    for _ in range(300):
        rows, columns = int(rng.integers(1, 2000)), int(rng.integers(2, 4))
        dtype = rng.choice([np.float32, np.float64])
        array = (rng.normal(size=(rows, columns)) * rng.uniform(0.01, 100)).astype(dtype)
        if rng.random() < 0.3:
            array[rng.integers(0, rows, 3), rng.integers(0, columns)] = rng.choice([np.nan, np.inf, -np.inf])
        assert same(column_min(array), array.min(axis=0)) and same(column_max(array), array.max(axis=0))
        mean, low, high = column_summary(array)
        assert same(mean, array.mean(axis=0, dtype=np.float64))
        assert same(low, array.min(axis=0).astype(np.float64))
        assert same(high, array.max(axis=0).astype(np.float64))
        assert same(finite_rows(array), np.isfinite(array).all(axis=-1))
        assert same(row_norms(array), np.linalg.norm(array, axis=-1))
        assert same(last_axis_max(array), array.max(axis=-1))
        assert same(last_axis_all(array > 0), (array > 0).all(axis=-1))
        stacked = array[: rows // 3 * 3].reshape(-1, 3, columns)
        assert same(row_norms(stacked), np.linalg.norm(stacked, axis=2))


def test_unique_rows_on_a_grid_or_sorted_equals_numpys_unique():
    rng = np.random.default_rng(12)
    for size, spread in ((0, 5), (1, 5), (50, 3), (4000, 40), (300, 10**6)):  # the last box is sparse: sorted
        for width in (2, 3):
            rows = rng.integers(-spread, spread, size=(size, width))
            assert same(unique_rows(rows), np.unique(rows, axis=0).reshape(-1, width).astype(np.int64))


def test_voxel_downsample_of_many_clouds_equals_each_alone():
    rng = np.random.default_rng(13)
    for _ in range(40):
        clouds = random_clouds(rng, int(rng.integers(1, 8)))
        together = voxel_downsample_clouds(clouds, 0.05)
        for cloud, result in zip(clouds, together, strict=True):
            assert same(result, voxel_downsample_reference(cloud, 0.05))
            assert result.base is None  # its own memory: an object's points keep no other cloud alive
    far = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [40000.0, 0.0, 0.0]])  # too many cells: sorted
    assert same(voxel_downsample(far, 0.05), voxel_downsample_reference(far, 0.05))
    mixed = [far, far.astype(np.float32)]  # each dtype divided as alone
    assert all(
        same(a, voxel_downsample_reference(c, 0.05))
        for a, c in zip(voxel_downsample_clouds(mixed, 0.05), mixed, strict=True)
    )


def test_dbscan_of_many_clouds_equals_each_alone_and_components_are_scipys():
    rng = np.random.default_rng(14)
    for _ in range(40):
        clouds = [voxel_downsample_reference(c, 0.05) for c in random_clouds(rng, int(rng.integers(1, 8)))]
        eps, min_points = float(rng.choice([0.05, 0.1])), int(rng.choice([2, 5, 10]))
        for cloud, kept in zip(clouds, largest_clusters(clouds, eps, min_points), strict=True):
            assert same(kept, largest_cluster_reference(cloud, eps, min_points))
    for _ in range(100):
        count = int(rng.integers(1, 200))
        edges = rng.integers(0, count, size=(int(rng.integers(0, 300)), 2))
        assert same(connected_components(edges, count), components_reference(edges, count))


def test_instance_pixel_counts_equal_numpys_bincount():
    rng = np.random.default_rng(7)
    for dtype, top in ((np.uint8, 255), (np.uint16, 60000), (np.uint16, 3), (np.int32, 900)):
        image = rng.integers(0, top + 1, size=(48, 64)).astype(dtype)
        counts = instance_pixel_counts(image)
        assert counts.dtype == np.int64 and np.array_equal(counts, np.bincount(image.ravel()))
    assert np.array_equal(instance_pixel_counts(np.zeros((4, 4), np.uint16)), [16])


def test_median_and_pixel_box_equal_numpys():
    rng = np.random.default_rng(15)
    for _ in range(500):
        values = (rng.random(int(rng.integers(1, 300))) * 5).astype(rng.choice([np.float32, np.float64]))
        if rng.random() < 0.5:
            values = np.round(values, 1).astype(values.dtype)  # ties
        result, expected = median(values), np.median(values)
        assert result == expected and np.asarray(result).dtype == np.asarray(expected).dtype
        height, width = rng.integers(1, 40, 2) * rng.choice([1, 8], 2)  # words of eight pixels, or not
        mask = np.zeros((height, width), dtype=bool)
        if rng.random() < 0.9:
            mask[rng.integers(0, height, 4), rng.integers(0, width, 4)] = True
        assert pixel_box(mask) == (mask_box(mask) if mask.any() else None)


def test_lifting_a_frame_at_once_equals_lifting_each_detection():
    rng = np.random.default_rng(16)
    config = GraphConfig(dbscan_min_points=3, min_points=3)
    for frame_id in range(10):
        depth = (1.0 + rng.random((SIZE, SIZE)) * 0.05 + np.linspace(0, 2, SIZE)[None]).astype(np.float32)
        depth[rng.random((SIZE, SIZE)) < 0.05] = 0.0
        frame = make_frame(frame_id, depth)
        detections = []
        for _ in range(6):
            r, c = rng.integers(0, SIZE - 8, 2)
            h, w = rng.integers(1, 30, 2)
            detections.append(
                detection(box_mask((r, r + h), (c, c + w)), str(rng.choice(["chair", "table"])))
            )
        detections.append(detection(np.zeros((SIZE, SIZE), bool), "chair"))  # empty: bad input
        expected = []
        for item in detections:
            points = detection_points(frame, item, config)
            if not isinstance(points, tuple):
                expected.append(points)
                continue
            box, raw = points
            kept = largest_cluster_reference(voxel_downsample_reference(raw, config.voxel_size), 0.1, 3)
            expected.append(admit(frame, item, box, kept, config))
        lifted = lift_detections(frame, detections, config)
        kept = [e for e in expected if isinstance(e, LiftedDetection)]
        assert len(lifted.detections) == len(kept)
        for got, want in zip(lifted.detections, kept, strict=True):
            assert same(got.points, want.points) and (got.category, got.box) == (want.category, want.box)
        assert lifted.bad_input == tuple(
            e.reason for e in expected if not isinstance(e, LiftedDetection) and e.bad_input
        )
        assert lifted.filtered == tuple(
            e.reason for e in expected if not isinstance(e, LiftedDetection) and not e.bad_input
        )


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")  # the wide pose's x
@pytest.mark.filterwarnings("error::RuntimeWarning")  # lift_box's own check warns of nothing
def test_lift_box_keeps_the_finite_points_whether_or_not_any_is_infinite():
    config = GraphConfig(lift_stride=2)
    depth = np.linspace(1.0, 3.0, SIZE * SIZE, dtype=np.float32).reshape(SIZE, SIZE)
    mask = box_mask((4, 40), (2, 60))
    x0, y0, x1, y1 = box = pixel_box(mask)
    wide = np.eye(4)
    wide[0, 0] = 1e39  # x beyond float32's range (inf) where |x_cam| > 0.34 m, finite elsewhere
    for pose in (np.eye(4), wide):
        frame = make_frame(0, depth, pose=pose)
        intrinsics = crop_intrinsics(FOCAL, FOCAL, CENTER, CENTER, x0, y0, 2)
        crop = np.s_[y0:y1:2, x0:x1:2]
        raw = lift_mask(mask[crop], depth[crop], intrinsics, pose, depth_min=0.1, depth_max=8.0)
        points = lift_box(frame, mask, box, config)
        assert same(points, raw[np.isfinite(raw).all(axis=1)])
        assert (0 < len(points) < len(raw)) if pose is wide else len(points) == len(raw)


def test_round_by_round_merges_equal_one_detection_at_a_time():
    rng = np.random.default_rng(17)
    config = GraphConfig()

    def seeded_builder() -> GraphBuilder:
        builder = GraphBuilder(config, ScriptedPerception({}), ["chair", "table"])
        for index in range(4):
            points = (rng.normal(size=(200, 3)) * 0.2 + index).astype(np.float32)
            obj = detection_object(lifted_at(points, "chair"), builder.graph.new_object_id(), 0, 0)
            builder.graph.objects[obj.object_id] = obj
        return builder

    def lifted_at(points, category):
        return LiftedDetection(points, category, 1.0, None, "kitchen", (0, 0, 4, 4))

    for trial in range(10):
        state = rng.bit_generator.state
        fast = seeded_builder()
        rng.bit_generator.state = state  # the same objects again
        slow = seeded_builder()
        lifted = [
            lifted_at((rng.normal(size=(80, 3)) * 0.2 + rng.integers(0, 4)).astype(np.float32), "table")
            for _ in range(6)
        ]
        targets = [None if rng.random() < 0.3 else int(rng.integers(0, 4)) for _ in lifted]  # repeats: rounds
        got = merge_detections(
            fast.graph,
            lifted,
            targets,
            frame_id=trial + 1,
            step=trial + 1,
            already_detected=set(),
            config=config,
        )
        want = merge_reference(slow.graph, lifted, targets, frame_id=trial + 1, step=trial + 1, config=config)
        assert got == want and fast.graph.objects.keys() == slow.graph.objects.keys()
        for object_id, obj in fast.graph.objects.items():
            other = slow.graph.objects[object_id]
            assert same(obj.points, other.points) and same(obj.center, other.center)
            assert (obj.category_votes, obj.boxes, obj.num_detections) == (
                other.category_votes,
                other.boxes,
                other.num_detections,
            )


def test_explored_map_contribution_equals_sorting_its_voxels_and_cells():
    rng = np.random.default_rng(18)
    config = NavigationConfig()
    navmap = NavMap(
        navigable=np.ones((80, 80), dtype=bool), origin=(-2.0, -2.0), resolution=0.05, floor_y=0.0
    )
    explored_map = ExploredMap(navmap, config)
    for frame_id in range(6):
        yaw = rng.uniform(0, 2 * np.pi)
        pose = np.eye(4)
        pose[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, -1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        pose[:3, 3] = [rng.uniform(-0.5, 0.5), 1.4, rng.uniform(-0.5, 0.5)]
        depth = (0.5 + rng.random((SIZE, SIZE)) * 0.2 + np.linspace(0, 3, SIZE)[:, None]).astype(np.float32)
        depth[rng.random((SIZE, SIZE)) < 0.05] = 0.0
        frame = make_frame(frame_id, depth, pose=pose)
        record = frame.record
        samples = explored.sample_grid(
            depth,
            record.intrinsics,
            pose,
            stride=config.depth_stride,
            depth_min=config.depth_min,
            depth_max=config.depth_max,
        )
        footprint = (
            config.depth_stride
            * depth[:: config.depth_stride, :: config.depth_stride].astype(np.float64)
            / FOCAL
        )
        fill = dict(spacing=config.surface_fill_spacing, max_stretch=config.surface_max_stretch)
        surface = surface_points_reference(samples, footprint, **fill)
        assert same(np.concatenate(list(explored.surface_point_chunks(samples, footprint, **fill))), surface)
        contribution = explored_map.contribution(frame)
        assert same(contribution.voxel_keys, np.unique(voxel_keys(surface, config.scene_voxel_size)))
        for cells in (contribution.free_cells, contribution.occupied_cells):
            assert same(cells, np.unique(cells)) and (len(cells) == 0 or cells.max() < 40 * 40)
    cells = rng.integers(-5, 45, size=(500, 2))  # the 40 x 40 grid and around it
    inside = (cells >= 0).all(1) & (cells < 40).all(1)
    assert same(explored_map._flat_inside(cells), np.unique(cells[inside, 0] * 40 + cells[inside, 1]))


def test_geodesic_sample_test_equals_the_row_wise_one():
    rng = np.random.default_rng(19)
    navigable = rng.random((30, 40)) > 0.2
    region = _region(NavMap(navigable=navigable, origin=(0.0, 0.0), resolution=0.1, floor_y=0.0))
    starts, ends = rng.uniform(-1, 41, size=(400, 2)), rng.uniform(-1, 41, size=(400, 2))
    starts[:50] = np.round(starts[:50])  # on grid vertices and lines
    ends[:50, 0] = starts[:50, 0]
    for counts in (np.full(400, 16), rng.integers(0, 30, 400)):
        expected = any_sample_blocked_reference(region, starts, ends, counts)
        assert same(region._any_sample_blocked(starts, ends, counts), expected)


def test_a_scene_decodes_a_frame_once_and_gives_it_read_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    scene = Dataset(write_tiny_dataset(tmp_path / "tiny")).scene("tiny0")
    reads = []
    read_image = reader.read_image
    monkeypatch.setattr(
        reader, "read_image", lambda path, kind: reads.append(kind) or read_image(path, kind=kind)
    )
    first = scene.load_frame(0)
    again = scene.load_frame(0)
    assert again is first and reads == ["rgb", "depth", "instances"]
    with pytest.raises(ValueError):
        first.rgb[0, 0, 0] = 1
    fresh = scene.read_frame(scene.frames[0])
    assert same(fresh.rgb, first.rgb) and same(fresh.depth, first.depth)
    monkeypatch.setattr(reader, "FRAME_CACHE_BYTES", 1)  # room for one frame: the older one is decoded again
    scene.load_frame(1)
    reads.clear()
    assert same(scene.load_frame(0).depth, fresh.depth) and reads == ["rgb", "depth", "instances"]


def test_distance_field_equals_the_undirected_dijkstra():
    rng = np.random.default_rng(20)
    navmap = NavMap(navigable=rng.random((30, 40)) > 0.3, origin=(0.0, 0.0), resolution=0.1, floor_y=0.0)
    graph = _grid_graph(navmap)
    for _ in range(5):
        sources = np.column_stack([rng.uniform(0, 4, 3), np.zeros(3), rng.uniform(0, 3, 3)])
        nodes = np.unique(_snap_nodes(graph, sources))
        expected = dijkstra(graph.adjacency, directed=False, indices=nodes, min_only=True)
        assert same(DistanceField(navmap, sources).distance(graph_positions(graph)), expected)


def graph_positions(graph) -> np.ndarray:
    """The centre of every node's cell, as world positions [N, 3]."""
    xz = graph.navmap.cell_to_world(graph.cell_of_node)
    return np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])


def floor_cells_along_reference(start_xz, ends_xz, cell_size):
    """Every sample of every ray at once, as [S, 2] rows."""
    step = cell_size / 2.0
    offsets = ends_xz - start_xz
    lengths = np.linalg.norm(offsets, axis=1)
    counts = np.maximum(np.ceil(lengths / step).astype(np.int64) - 1, 0)
    if counts.sum() == 0:
        return np.zeros((0, 2), dtype=np.int64)
    ray = np.repeat(np.arange(len(ends_xz)), counts)
    first = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - np.repeat(first, counts)) * step
    directions = offsets / np.maximum(lengths, 1e-12)[:, None]
    samples = start_xz + directions[ray] * t[:, None]
    return np.floor(samples[:, ::-1] / cell_size).astype(np.int64)


def test_floor_cells_along_rays_in_chunks_equal_all_at_once():
    rng = np.random.default_rng(21)
    for rays in (0, 1, 30, 3000):  # 3000 rays of up to 40 samples: several chunks
        start = rng.uniform(0, 4, 2)
        ends = start + rng.uniform(-2, 2, size=(rays, 2))
        assert same(
            explored.floor_cells_along(start, ends, 0.1), floor_cells_along_reference(start, ends, 0.1)
        )
