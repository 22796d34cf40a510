"""Visibility-based Viewpoint Decision (Algorithm 2): hand-worked scenes, fallbacks, both scorers agreeing."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from msgnav_replay.config import NavigationConfig, VVDConfig, load_config
from msgnav_replay.dataset import Frame, FrameRecord, NavMap
from msgnav_replay.navigation import (
    ExploredMap,
    candidate_viewpoints,
    choose_viewpoint,
    nearest_viewpoint,
    visibility_scores,
    visibility_scores_reference,
)

SCORERS = [visibility_scores, visibility_scores_reference]

CONFIG = VVDConfig(radii=(0.5,), num_angles=4, camera_height=1.0, obstruction_distance=0.05)
"""Four candidates at 1 m height, 0.5 m from the centroid: +x, +z, -x, -z (theta = 0, pi/2, pi, 3 pi/2)."""

TARGET = np.array([[0.0, 0.9, 0.0], [0.0, 1.0, 0.0], [0.0, 1.1, 0.0]])
"""A vertical stick, centroid (0, 1, 0). From a candidate on its side, the ray to the lowest point passes
0.098 m from the middle one (> tau), so the stick does not hide itself."""


def open_navmap() -> NavMap:
    return NavMap(np.ones((40, 40), bool), np.array([-2.0, -2.0]), 0.1, 0.0)


def wall(x: float) -> np.ndarray:
    """A dense wall (2 cm spacing) in the plane x = const, y in [0, 2], z in [-1, 1]."""
    y, z = np.meshgrid(np.arange(0.0, 2.0, 0.02), np.arange(-1.0, 1.0, 0.02))
    return np.stack([np.full(y.size, x), y.ravel(), z.ravel()], 1)


def test_candidates_lie_on_the_circle_at_camera_height():
    candidates = candidate_viewpoints(np.array([1.0, 0.4, 2.0]), 0.2, CONFIG)
    # v = (c_x + r cos theta, floor_y + h, c_z + r sin theta) for theta = 0, 90, 180, 270 degrees.
    expected = [[1.5, 1.2, 2.0], [1.0, 1.2, 2.5], [0.5, 1.2, 2.0], [1.0, 1.2, 1.5]]
    np.testing.assert_allclose(candidates, expected, atol=1e-12)


@pytest.mark.parametrize("scorer", SCORERS)
def test_vvd_wall_hides_one_side_and_a_post_hides_one_point(scorer):
    # The wall at x = -0.25 stands between the -x candidate (-0.5, 1, 0) and the stick: every ray crosses
    # it, score 0. A small obstacle at (0, 1.07, 0.25) lies 0.02 m from the +z candidate's ray to the top
    # point (that ray is at y = 1.05 where z = 0.25) but 0.07 m and 0.12 m from its rays to the others:
    # score 2/3. The +x and -z sides are open: score 1. The stick's own points are in the scene cloud.
    post = np.array([[0.0, 1.07, 0.25]])
    scene = np.concatenate([wall(-0.25), post, TARGET])
    decision = choose_viewpoint(TARGET, scene, open_navmap(), CONFIG, scorer=scorer)
    np.testing.assert_allclose(decision.scores, [1.0, 2.0 / 3.0, 0.0, 1.0])
    assert decision.traversable.all()
    assert decision.best_index == 0  # ties between +x and -z go to the lowest index
    assert decision.fallback_reason is None
    np.testing.assert_allclose(decision.position, [0.5, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("scorer", SCORERS)
@pytest.mark.parametrize(("margin", "expected"), [(None, 0.0), (0.05, 0.0), (0.15, 1.0)])
def test_ray_end_margin_decides_whether_a_grazing_neighbour_blocks(scorer, margin, expected):
    # Ray from v = (0, 0, 0) to p = (1, 0, 0); the target's neighbouring point q = (0.93, 0.03, 0) lies 0.07 m
    # before p and 0.03 m off the ray. With m = tau = 0.05 the ray is tested up to t = 0.95, and its sample
    # at t = 0.93 is 0.03 m < tau from q: blocked. With m = 0.15 it stops at t = 0.85, 0.085 m from q and
    # 0.15 m from p: visible.
    v, p, q = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.array([[0.93, 0.03, 0.0]])
    scores = scorer(v, p, np.concatenate([p, q]), 0.05, margin)
    np.testing.assert_allclose(scores, [expected])


def closed_shell(half: float) -> np.ndarray:
    """The six faces of the cube [-half, half]^3 as points 2 cm apart."""
    grid = np.arange(-half, half + 1e-4, 0.02)
    a, b = np.meshgrid(grid, grid)
    faces = []
    for axis in range(3):
        for side in (-half, half):
            face = np.zeros((a.size, 3))
            face[:, axis] = side
            face[:, [i for i in range(3) if i != axis]] = np.stack([a.ravel(), b.ravel()], 1)
            faces.append(face)
    return np.concatenate(faces)


@pytest.mark.parametrize("scorer", SCORERS)
def test_vvd_falls_back_when_all_candidates_score_zero(scorer):
    # A closed shell of points 0.2 m around the stick blocks every ray.
    shell = closed_shell(0.2) + [0.0, 1.0, 0.0]
    decision = choose_viewpoint(TARGET, np.concatenate([shell, TARGET]), open_navmap(), CONFIG, scorer=scorer)
    np.testing.assert_allclose(decision.scores, 0.0)
    assert decision.best_index is None
    assert decision.fallback_reason == "all candidates score 0"
    np.testing.assert_allclose(decision.position, [0.0, 0.0, 0.0])  # the centroid's own (navigable) cell


def test_vvd_falls_back_when_no_candidate_is_traversable():
    navigable = np.zeros((40, 40), bool)
    navigable[22, 25] = True  # the cell of (0.5, 0.2): x in [0.5, 0.6), z in [0.2, 0.3)
    navmap = NavMap(navigable, np.array([-2.0, -2.0]), 0.1, 0.0)
    decision = choose_viewpoint(TARGET, TARGET, navmap, CONFIG)
    assert not decision.traversable.any() and np.isnan(decision.scores).all()
    assert decision.fallback_reason == "no traversable candidate"
    np.testing.assert_allclose(decision.position, [0.55, 0.0, 0.25])  # that cell's centre


@pytest.mark.parametrize("scorer", SCORERS)
def test_snapped_candidates_are_scored_before_the_fallback_when_asked(scorer):
    # Only the cell of (0.55, 0.25) is navigable: none of the four candidates is. Snapped, all four land on
    # that cell's centre (one candidate after dropping repeats), 0.60 m from the stick, which it sees whole.
    navigable = np.zeros((40, 40), bool)
    navigable[22, 25] = True
    navmap = NavMap(navigable, np.array([-2.0, -2.0]), 0.1, 0.0)
    snapping = dataclasses.replace(CONFIG, snap_candidates=True)
    decision = choose_viewpoint(TARGET, TARGET, navmap, snapping, scorer=scorer)
    assert decision.snapped == 1 and decision.best_index == 4 and decision.fallback_reason is None
    np.testing.assert_allclose(decision.candidates[4], [0.55, 1.0, 0.25])
    np.testing.assert_allclose(decision.scores[4], 1.0)
    np.testing.assert_allclose(decision.position, [0.55, 0.0, 0.25])
    # A wall between that point and the stick: the snapped candidate scores 0, so VVD falls back.
    blocked = choose_viewpoint(TARGET, np.concatenate([TARGET, wall(0.3)]), navmap, snapping, scorer=scorer)
    assert blocked.fallback_reason == "no traversable candidate" and blocked.best_index is None


@pytest.mark.parametrize("scorer", SCORERS)
def test_rings_widen_step_by_step_when_none_of_their_candidates_is_traversable(scorer):
    # Furniture all round the stick up to 0.8 m: the ring r = 0.5 lies inside it. The floor is free only in
    # the cells of x in [1.0, 1.1), z in [-0.1, 0.1) (a strip beyond it). Widened by 0.25 m: r = 0.75, still
    # inside; by 0.5 m: r = 1.0, whose +x candidate (1.0, 1.0, 0.0) is in that strip and sees the stick.
    navigable = np.zeros((40, 40), bool)
    navigable[19:21, 30] = True  # rows 19, 20: z in [-0.1, 0.1); column 30: x in [1.0, 1.1)
    navmap = NavMap(navigable, np.array([-2.0, -2.0]), 0.1, 0.0)
    widening = dataclasses.replace(CONFIG, widen_step=0.25, max_widenings=4)
    decision = choose_viewpoint(TARGET, TARGET, navmap, widening, scorer=scorer)
    assert decision.widened == 2 and decision.fallback_reason is None and decision.best_index == 0
    np.testing.assert_allclose(
        decision.candidates[:, [0, 2]], [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], atol=1e-12
    )
    np.testing.assert_allclose(decision.position, [1.0, 0.0, 0.0], atol=1e-12)
    # One widening allowed: r = 0.75 is the widest tried, nothing is traversable, VVD falls back.
    short = choose_viewpoint(TARGET, TARGET, navmap, dataclasses.replace(widening, max_widenings=1))
    assert short.widened == 1 and short.fallback_reason == "no traversable candidate"
    # None allowed (the paper): the rings R alone, then the fallback.
    paper = choose_viewpoint(TARGET, TARGET, navmap, dataclasses.replace(widening, max_widenings=0))
    assert paper.widened == 0 and paper.fallback_reason == "no traversable candidate"
    np.testing.assert_allclose(np.linalg.norm(paper.candidates[:, [0, 2]], axis=1), 0.5)


def test_vvd_keeps_only_traversable_candidates():
    navigable = np.ones((40, 40), bool)
    navigable[20, 25] = False  # the +x candidate (0.5, z = 0) falls in cell row 20, col 25
    navmap = NavMap(navigable, np.array([-2.0, -2.0]), 0.1, 0.0)
    decision = choose_viewpoint(TARGET, TARGET, navmap, CONFIG)
    np.testing.assert_array_equal(decision.traversable, [False, True, True, True])
    assert np.isnan(decision.scores[0]) and decision.best_index == 1


def test_target_without_points_has_a_defined_outcome():
    empty = np.zeros((0, 3))
    decision = choose_viewpoint(empty, TARGET, open_navmap(), CONFIG)
    assert decision.position is None and decision.fallback_reason == "target has no points"
    assert decision.candidates.shape == (0, 3) and decision.best_index is None
    decision = choose_viewpoint(empty, TARGET, open_navmap(), CONFIG, fallback_position=[0.31, 1.0, 0.42])
    np.testing.assert_allclose(decision.position, [0.31, 0.0, 0.42])
    nan_only = np.full((2, 3), np.nan)
    assert choose_viewpoint(nan_only, TARGET, open_navmap(), CONFIG).fallback_reason == "target has no points"


def test_nearest_viewpoint_is_the_navigable_point_nearest_the_centroid():
    navigable = np.ones((40, 40), bool)
    navigable[18:23, 18:23] = False  # a 0.5 m block under the target: x, z in [-0.2, 0.3)
    navmap = NavMap(navigable, np.array([-2.0, -2.0]), 0.1, 0.0)
    decision = nearest_viewpoint(TARGET, navmap)
    # The centroid (0, 0) sits on a cell corner; the nearest navigable cell centres are (-0.25, +-0.05) and
    # (+-0.05, -0.25) (columns / rows 17), at sqrt(0.25^2 + 0.05^2) = 0.25495 m.
    assert np.linalg.norm(decision.position[[0, 2]]) == pytest.approx(np.hypot(0.25, 0.05))
    assert decision.method == "nearest" and decision.fallback_reason is None


def test_fast_and_reference_scorers_agree_on_a_cluttered_scene():
    rng = np.random.default_rng(3)
    target = rng.normal([0.0, 0.7, 0.0], 0.12, size=(150, 3))
    clutter = rng.uniform([-1.0, 0.0, -1.0], [1.0, 1.8, 1.0], size=(1500, 3))
    floor = np.stack(np.meshgrid(np.arange(-1, 1, 0.05), [0.0], np.arange(-1, 1, 0.05)), -1).reshape(-1, 3)
    scene = np.concatenate([target, clutter, floor])
    config = VVDConfig(max_target_points=100, seed=5, camera_height=1.5)
    fast = choose_viewpoint(target, scene, open_navmap(), config)
    reference = choose_viewpoint(target, scene, open_navmap(), config, scorer=visibility_scores_reference)
    assert fast.best_index == reference.best_index
    assert np.nanmax(np.abs(fast.scores - reference.scores)) <= 0.02
    assert 0.0 < np.nanmax(fast.scores) < 1.0  # a scene where occlusion actually decides something


def test_subsampling_is_seeded():
    rng = np.random.default_rng(0)
    target = rng.normal([0.0, 0.7, 0.0], 0.1, size=(400, 3))
    scene = np.concatenate([target, rng.uniform([-1, 0, -1], [1, 1.8, 1], size=(800, 3))])
    config = VVDConfig(max_target_points=50, seed=1, camera_height=1.5)
    first = choose_viewpoint(target, scene, open_navmap(), config)
    again = choose_viewpoint(target, scene, open_navmap(), config)
    np.testing.assert_array_equal(first.scores, again.scores)
    # Scores are fractions of the 50 sub-sampled points.
    np.testing.assert_allclose(first.scores * 50, np.round(first.scores * 50), atol=1e-9)


def test_the_public_code_profile_sets_every_difference_from_the_paper():
    """Guards the profile's claim to run VVD as the public code does: it set two of its six differences."""
    profile = Path(__file__).parents[1] / "configs" / "vvd-public-code.toml"
    vvd = load_config(profile).vvd
    assert vvd.radii == (0.75,)
    assert vvd.ray_end_margin == pytest.approx(3 * vvd.obstruction_distance) and vvd.snap_candidates
    assert (vvd.occluders, vvd.traversability, vvd.fallback) == ("objects", "explored", "bbox-corner")
    assert vvd.max_widenings == 0  # the public code's circle never widens
    paper = VVDConfig()
    assert (paper.radii, paper.ray_end_margin, paper.snap_candidates) == ((0.5, 0.75), None, False)
    assert (paper.occluders, paper.traversability, paper.fallback) == ("scene", "navmap", "nearest")


def test_bbox_corner_fallback_goes_next_to_the_box_edge_nearest_the_agent():
    # A box x in [-0.2, 0.2], y in [0.5, 1.0], z in [-0.1, 0.1] inside a closed shell (every ray blocked).
    # The middles of its bottom edges: (-0.2, 0.5, 0), (0.2, 0.5, 0), (0, 0.5, -0.1), (0, 0.5, 0.1); an agent
    # at (3, 0, 0.5) is nearest (0.2, 0.5, 0) (2.86 m against 3.0 and 3.03), whose floor point is navigable.
    box = np.array([[x, y, z] for x in (-0.2, 0.2) for y in (0.5, 1.0) for z in (-0.1, 0.1)])
    shell = closed_shell(0.3) + [0.0, 0.75, 0.0]
    config = dataclasses.replace(CONFIG, fallback="bbox-corner")
    decision = choose_viewpoint(
        box, np.concatenate([shell, box]), open_navmap(), config, agent_position=np.array([3.0, 0, 0.5])
    )
    assert decision.fallback_reason == "all candidates score 0"
    np.testing.assert_allclose(decision.position, [0.2, 0.0, 0.0], atol=1e-9)
    paper = choose_viewpoint(
        box, np.concatenate([shell, box]), open_navmap(), CONFIG, agent_position=np.array([3.0, 0, 0.5])
    )
    np.testing.assert_allclose(paper.position, [0.0, 0.0, 0.0], atol=1e-9)  # the centroid's floor point


# -- occlusion by observed surfaces ------------------------------------------------------------------------


def partition_view(size: int = 256, focal: float = 73.9, partition_z: float = 4.5) -> Frame:
    """A view like the sample's (256 px, fx 73.9, hfov 120 degrees) from (0, 1.5, 0) along world +z, at a
    partition filling the image at depth ``partition_z``. With the explored map's stride of 4 pixels its
    depth samples lie 4 * 4.5 / 73.9 = 0.24 m apart on the partition: far wider than a 5 cm scene voxel."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([-1.0, -1.0, 1.0])  # camera x = world -x, y (down) = world -y, z = world +z
    pose[:3, 3] = [0.0, 1.5, 0.0]
    depth = np.full((size, size), partition_z, np.float32)
    record = FrameRecord(
        0, 0, "rgb.png", "depth.png", None, pose, focal, focal, size / 2, size / 2, size, size, 1.0
    )
    return Frame(record, np.zeros((size, size, 3), np.uint8), depth, None)


def partition_scene() -> tuple[np.ndarray, NavMap]:
    navmap = NavMap(
        np.ones((160, 120), bool), np.array([-3.0, -1.0]), 0.05, 0.0
    )  # x in [-3, 3], z in [-1, 7]
    explored = ExploredMap(navmap, NavigationConfig())
    explored.integrate(partition_view())
    return explored.scene_points(), navmap


@pytest.mark.parametrize("scorer", SCORERS)
def test_candidates_behind_an_observed_partition_see_nothing_of_a_target_on_its_far_side(scorer):
    """Guards the porous scene cloud: the explored map kept only the voxels of the depth samples (0.24 m
    apart on this partition), so rays passed between them and a candidate behind a 2.2 m partition scored
    about 0.1 for a plant on its far side, whose true visibility is 0."""
    scene, navmap = partition_scene()
    # a plant 0.4 m beyond the partition (z = 4.9), 0.3 m tall; candidates 0.5 m and 0.75 m around it
    y, x = np.meshgrid(np.linspace(0.85, 1.15, 7), np.linspace(-0.1, 0.1, 5))
    plant = np.stack([x.ravel(), y.ravel(), np.full(x.size, 4.9)], 1)
    config = VVDConfig(radii=(0.5, 0.75), num_angles=20, camera_height=1.0)
    decision = choose_viewpoint(plant, np.concatenate([scene, plant]), navmap, config, scorer=scorer)
    in_front = decision.candidates[:, 2] < 4.5 - 0.05  # on the camera's side of the partition
    # z = 4.9 + r sin(theta) < 4.45 for theta = 18 k degrees: 3 candidates at r = 0.5 (sin < -0.9: 252, 270,
    # 288) and 5 at r = 0.75 (sin < -0.6: 234 ... 306)
    assert in_front.sum() == 8
    np.testing.assert_array_equal(decision.scores[in_front], 0.0)
    assert decision.scores[~in_front].max() == 1.0  # beyond it, in the open, the plant is seen whole


@pytest.mark.parametrize("scorer", SCORERS)
def test_a_target_in_the_open_scores_one_from_its_open_side(scorer):
    # The stick of TARGET moved in front of the partition (z = 3.5): every candidate on the camera's side
    # sees all of it (it does not hide itself, see TARGET); the partition 1 m behind it hides nothing.
    scene, navmap = partition_scene()
    stick = TARGET + [0.0, 0.0, 3.5]
    config = VVDConfig(radii=(0.5,), num_angles=8, camera_height=1.0)
    decision = choose_viewpoint(stick, np.concatenate([scene, stick]), navmap, config, scorer=scorer)
    facing_camera = decision.candidates[:, 2] < 3.5 - 0.1
    assert facing_camera.sum() == 3
    np.testing.assert_array_equal(decision.scores[facing_camera], 1.0)


@pytest.mark.parametrize("scorer", SCORERS)
def test_a_point_closer_than_tau_to_the_segment_between_samples_blocks_it(scorer):
    """Guards exactness: both scorers sampled the segment (tau / 2 and tau / 4 apart) and missed a scene
    point that comes within tau of it only between two samples."""
    # Ray (0, 0, 0) -> (1, 0, 0), margin 0: the segment is x in [0, 1]. The fast scorer sampled it at
    # n = ceil(1 / 0.025) + 1 = 41 fractions, 0.025 apart; the point (0.5125, 0.049, 0) is 0.049 < tau = 0.05
    # from the segment but sqrt(0.0125^2 + 0.049^2) = 0.0506 from the nearest samples (x = 0.5, 0.525).
    v, p = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]])
    blocker = np.array([[0.5125, 0.049, 0.0]])
    np.testing.assert_array_equal(scorer(v, p, blocker, 0.05, 0.0), [0.0])
    np.testing.assert_array_equal(
        scorer(v, p, blocker + [0, 0.0011, 0], 0.05, 0.0), [1.0]
    )  # 0.0501 off: clear


def test_public_code_options_take_objects_as_occluders_and_explored_free_cells_as_traversable():
    """Guards the profile's options reaching the last mile: occluders were always the observed scene and
    traversability always the nav map."""
    from msgnav_replay.graph import GraphObject, SceneGraph
    from msgnav_replay.navigation import FREE
    from msgnav_replay.replay._last_mile import explored_free, last_mile, occluder_points

    navmap = NavMap(np.ones((160, 120), bool), np.array([-3.0, -1.0]), 0.05, 0.0)
    explored = ExploredMap(navmap, NavigationConfig())
    explored.integrate(partition_view())
    stick = GraphObject(0, "plant", (TARGET + [0.0, 0.0, 3.5]).astype(np.float32))
    graph = SceneGraph(objects={0: stick})
    paper = VVDConfig(camera_height=1.5)
    public = VVDConfig(camera_height=1.5, occluders="objects", traversability="explored")
    # occluders: the partition's voxels, or only the objects' points
    assert len(occluder_points(paper, explored, graph)) == len(explored.scene_points())
    np.testing.assert_array_equal(occluder_points(public, explored, graph), stick.points)
    # traversability: the explored grid's free cells (floor seen between the camera and the partition)
    free = explored_free(explored)
    np.testing.assert_array_equal(free.navigable, explored.states == FREE)
    here = np.array([0.0, 0.0, 0.0])
    mile = last_mile(stick, occluder_points(public, explored, graph), navmap, here, public, explored=explored)
    candidates = np.array(mile.vvd.candidates)
    seen_free = free.is_navigable(candidates[:, [0, 2]])
    assert 0 < seen_free.sum() < len(candidates)  # the floor near the stick was only partly in view
    scored = np.array(mile.vvd.scores) > 0
    assert not (scored & ~seen_free).any()  # no candidate outside the seen free floor was scored
