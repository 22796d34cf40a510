"""Navigation geometry: geodesics on the nav map, snapping, the explored map and its frontiers."""

import math

import numpy as np
import pytest

from msgnav_replay.config import NavigationConfig
from msgnav_replay.dataset import Frame, FrameRecord, NavMap
from msgnav_replay.navigation import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    DistanceField,
    ExploredMap,
    StoredView,
    frontier_clusters,
    geodesic_distance,
    nearest_navigable,
    shortest_path,
    snap_counts,
)
from msgnav_replay.navigation._frontiers import best_view

# -- geodesics ---------------------------------------------------------------------------------------------

L_SHAPE = """
..#..
..#..
..#..
..##.
.....
"""


def navmap_from(drawing: str, resolution: float, origin=(0.0, 0.0)) -> NavMap:
    rows = [line for line in drawing.strip().splitlines()]
    navigable = np.array([[ch == "." for ch in row] for row in rows])
    return NavMap(navigable, np.array(origin, dtype=float), resolution, 0.0)


def cell_centre(navmap: NavMap, row: int, col: int) -> np.ndarray:
    x, z = navmap.cell_to_world(np.array([row, col]))
    return np.array([x, navmap.floor_y, z])


def test_geodesic_goes_around_an_l_shaped_obstacle_without_cutting_corners():
    navmap = navmap_from(L_SHAPE, resolution=0.5)
    start, goal = cell_centre(navmap, 0, 0), cell_centre(navmap, 0, 4)
    # By hand, in cells: (0,0) -> (4,1) is 1 diagonal + 3 straight = sqrt2 + 3 (column 0-1 is open);
    # (4,1) -> (4,2): the diagonal (3,1)->(4,2) would cut past blocked (3,2), so 1 straight;
    # (4,2) -> (4,3) -> (4,4): 2, the diagonal (4,3)->(3,4) would cut past blocked (3,3);
    # (4,4) -> (0,4): 4 straight ((3,4)->(2,3) cuts past (3,3) too). Total 10 + sqrt2 cells, times 0.5 m.
    expected = 0.5 * (10.0 + math.sqrt(2.0))
    assert geodesic_distance(navmap, start, goal[None]) == pytest.approx(expected)
    path = shortest_path(navmap, start, goal)
    assert path.length == pytest.approx(expected)
    np.testing.assert_allclose(path.positions[0], start)
    np.testing.assert_allclose(path.positions[-1], goal)
    cells = navmap.world_to_cell(path.positions[:, [0, 2]])
    assert navmap.navigable[cells[:, 0], cells[:, 1]].all()
    steps = np.diff(cells, axis=0)
    assert np.abs(steps).max() == 1
    step_lengths = np.where(np.abs(steps).sum(1) == 2, math.sqrt(2.0), 1.0) * 0.5
    assert step_lengths.sum() == pytest.approx(expected)
    for (r0, c0), (dr, dc) in zip(cells[:-1], steps, strict=True):
        if dr and dc:  # no diagonal step slips past a blocked cell
            assert navmap.navigable[r0 + dr, c0] and navmap.navigable[r0, c0 + dc]


def test_geodesic_to_the_nearest_of_several_goals_and_multi_source_field():
    navmap = navmap_from(".....", resolution=0.25)
    goals = np.stack([cell_centre(navmap, 0, 0), cell_centre(navmap, 0, 4)])
    # From cell 1: 1 cell to goal 0, 3 cells to goal 4 -> 0.25 m.
    assert geodesic_distance(navmap, cell_centre(navmap, 0, 1), goals) == pytest.approx(0.25)
    field = DistanceField(navmap, goals)
    np.testing.assert_allclose(field.grid[0], [0.0, 0.25, 0.5, 0.25, 0.0])
    assert geodesic_distance(navmap, goals[0], np.zeros((0, 3))) == math.inf


def test_unreachable_goal_is_infinite_and_has_an_empty_path():
    navmap = navmap_from("..#..", resolution=1.0)
    start, goal = cell_centre(navmap, 0, 0), cell_centre(navmap, 0, 4)
    assert geodesic_distance(navmap, start, goal[None]) == math.inf
    path = shortest_path(navmap, start, goal)
    assert path.length == math.inf and path.positions.shape == (0, 3)


def test_nearest_navigable_snaps_blocked_and_off_map_positions():
    navmap = navmap_from("###\n###\n##.", resolution=1.0)  # only cell (2, 2), centre (2.5, 2.5), is navigable
    before = snap_counts.copy()
    np.testing.assert_allclose(nearest_navigable(navmap, [0.5, 1.7, 0.5]), [2.5, 0.0, 2.5])
    np.testing.assert_allclose(nearest_navigable(navmap, [-4.0, 0.0, 9.0]), [2.5, 0.0, 2.5])
    # A navigable position keeps its x, z and gets the floor's y.
    np.testing.assert_allclose(nearest_navigable(navmap, [2.2, 1.5, 2.9]), [2.2, 0.0, 2.9])
    assert snap_counts["not navigable"] == before["not navigable"] + 1
    assert snap_counts["off the map"] == before["off the map"] + 1


def test_agent_on_a_non_navigable_cell_is_snapped_not_refused():
    navmap = navmap_from(L_SHAPE, resolution=1.0)
    before = snap_counts["not navigable"]
    on_obstacle = np.array(
        [2.4, 0.0, 0.5]
    )  # blocked cell (0, 2); nearest navigable centre (1.5, 0.5) of (0, 1)
    distance = geodesic_distance(navmap, on_obstacle, cell_centre(navmap, 0, 0)[None])
    assert snap_counts["not navigable"] == before + 1
    assert distance == pytest.approx(1.0)  # (0, 1) -> (0, 0): one straight step of 1 m


# -- explored map ------------------------------------------------------------------------------------------

CAMERA = np.array([1.0, 1.52, 1.0])
"""Looking along world +z at a wall at z = 3.01 over a floor at y = 0.02 (clear of voxel boundaries)."""


def wall_frame(frame_id: int = 7, *, depth: bool = True, pose_nan: bool = False) -> Frame:
    """A 40x40 view (fx = fy = 20, hfov 90 degrees) from CAMERA looking along +z, rendered analytically:
    a pixel's camera ray is (-(u - cx) / fx, -(v - cy) / fy, 1) in world axes, so it meets the floor at
    depth 1.5 fy / (v - cy) (v > cy) and the wall at depth 3.01 - 1 = 2.01."""
    size, focal = 40, 20.0
    pose = np.eye(4)
    pose[:3, :3] = np.diag([-1.0, -1.0, 1.0])  # camera x = world -x, y (down) = world -y, z = world +z
    pose[:3, 3] = CAMERA
    if pose_nan:
        pose[0, 3] = np.nan
    v = np.arange(size)[:, None].repeat(size, 1).astype(float)
    below = (v - size / 2) > 0
    floor_depth = np.where(below, 1.5 * focal / np.where(below, v - size / 2, 1.0), np.inf)
    image = np.minimum(floor_depth, 2.01).astype(np.float32)
    record = FrameRecord(
        frame_id, 0, "rgb.png", "depth.png", None, pose, focal, focal, size / 2, size / 2, size, size, 1000.0
    )
    return Frame(record, np.zeros((size, size, 3), np.uint8), image if depth else None, None)


def explored_map() -> ExploredMap:
    navmap = NavMap(np.ones((80, 80), bool), np.zeros(2), 0.05, 0.02)  # 4 m x 4 m
    return ExploredMap(
        navmap, NavigationConfig(occupancy_resolution=0.1, depth_stride=1, frontier_min_cells=3)
    )


def state_at(explored: ExploredMap, x: float, z: float) -> int:
    return int(explored.states[int(z / explored.resolution), int(x / explored.resolution)])


def test_explored_map_marks_floor_free_wall_occupied_and_behind_unknown():
    explored = explored_map()
    assert explored.integrate(wall_frame())
    assert explored.states.shape == (40, 40)
    assert state_at(explored, 1.0, 2.0) == FREE  # floor between the camera and the wall
    assert state_at(explored, 1.0, 1.05) == FREE  # under the camera
    assert state_at(explored, 1.0, 3.05) == OCCUPIED  # the wall's cell (z in [3.0, 3.1))
    assert state_at(explored, 1.0, 3.5) == UNKNOWN  # behind the wall
    assert state_at(explored, 1.0, 0.5) == UNKNOWN  # behind the camera
    assert state_at(explored, 3.5, 1.5) == UNKNOWN  # outside the 90 degree field of view
    points = explored.scene_points()
    assert points.dtype == np.float32 and points.shape[1] == 3
    # Wall points lie at z = 3.01: voxel index 60, centre 3.025; nothing lies beyond the wall.
    assert points[:, 2].max() == pytest.approx(3.025, abs=1e-6)
    assert points[:, 1].min() == pytest.approx(0.025, abs=1e-6)  # the floor (y = 0.02) is in voxel 0


def test_scene_points_grow_with_the_area_seen_not_the_frames():
    explored = explored_map()
    explored.integrate(wall_frame(1))
    count = len(explored.scene_points())
    explored.integrate(wall_frame(2))
    assert len(explored.scene_points()) == count


def test_frames_without_depth_or_with_nan_pose_are_skipped_and_counted():
    explored = explored_map()
    assert not explored.integrate(wall_frame(1, depth=False))
    assert not explored.integrate(wall_frame(2, pose_nan=True))
    assert explored.skipped == {"no depth": 1, "non-finite pose": 1}
    assert len(explored.scene_points()) == 0 and (explored.states == UNKNOWN).all()


# -- frontiers ---------------------------------------------------------------------------------------------

FRONTIER_GRID = """
UUUUUUUUUU
UUUUUUUUUU
FFFFFFOOFF
FFFFFFFFFF
FFFFFFFFFF
FFFFFFFFFF
FFFFFFFFUF
FFFFFFFFFF
"""


def test_frontier_clusters_on_a_hand_drawn_grid():
    codes = {"U": UNKNOWN, "F": FREE, "O": OCCUPIED}
    states = np.array([[codes[c] for c in row] for row in FRONTIER_GRID.strip().splitlines()], np.uint8)
    clusters = frontier_clusters(states, min_cells=3)
    # By hand: row 2 cols 0-5 border the unknown rows (6 cells; cols 6-7 are occupied); row 2 cols 8-9
    # form a 2-cell cluster, dropped; the unknown hole at (6, 8) makes a diamond of its 4 neighbours.
    # Column 0 cells below row 2 are not frontiers: off the grid is not unknown.
    assert len(clusters) == 2
    np.testing.assert_array_equal(clusters[0], [[2, c] for c in range(6)])
    np.testing.assert_array_equal(clusters[1], [[5, 8], [6, 7], [6, 9], [7, 8]])
    assert frontier_clusters(np.full((4, 4), FREE, np.uint8), min_cells=1) == []  # nothing left to explore


def test_frontier_image_is_the_nearest_view_that_sees_it():
    def view(frame_id, camera, forward):
        return StoredView(frame_id, np.array(camera, float), np.array(forward, float), math.pi / 4)

    target = np.array([3.0, 0.5])
    views = {
        1: view(1, [0, 0], [1, 0]),  # angle atan(0.5 / 3) = 9.5 degrees: in view, 3.04 m away
        2: view(2, [0, 0], [0, 1]),  # angle 80.5 degrees: out of view
        3: view(3, [2, 0.5], [-1, 0]),  # 1 m away but looking away: out of view
    }
    assert best_view(target, views) == 1
    views[4] = view(4, [2, 0], [1, 0])  # angle atan(0.5 / 1) = 26.6 degrees, 1.12 m: nearest in view
    assert best_view(target, views) == 4
    assert best_view(target, {}) is None


def test_explored_map_frontiers_after_one_view():
    explored = explored_map()
    assert explored.frontiers(CAMERA) == []  # nothing seen: no free cell, no frontier
    explored.integrate(wall_frame(7))
    frontiers = explored.frontiers(CAMERA)
    assert frontiers, "the sides of the view cone border unknown cells"
    distances = [np.linalg.norm(f.position[[0, 2]] - CAMERA[[0, 2]]) for f in frontiers]
    assert distances == sorted(distances)
    states = explored.states
    for index, frontier in enumerate(frontiers):
        assert frontier.index == index and frontier.size == len(frontier.cells) >= 3
        assert (states[frontier.cells[:, 0], frontier.cells[:, 1]] == FREE).all()
        assert frontier.position[1] == 0.02
        assert frontier.frame_id == 7
    assert all(f.frame_id is None for f in explored.frontiers(CAMERA, frames_seen=[]))
