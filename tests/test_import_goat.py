"""``datasets import goat-hm3d`` on tiny inputs written in HM3D's and GOAT-Bench's real layouts
(``_hm3d_inputs``: a two-room textured glTF with an upper storey, its semantic glTF and semantic.txt, and a
gzipped content file with object, description and image subtasks): the result validates, keeps GOAT's
subtasks, targets, view points and goal cameras, drops and counts what it cannot keep, fails on bad input in
one line with nothing left behind, and ``local/oracle`` finds its targets in route and explore mode."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _hm3d_inputs import (
    BED_PICTURE_POSITION,
    BED_RGB,
    FRIDGE_LO,
    OFF_MAP_VIEW_POINT,
    UPPER_FLOOR_Y,
    GlbWriter,
    goat_content,
    goat_import_content,
    write_goat_split,
    write_two_room_scene,
)
from _import_checks import assert_fails_cleanly, oracle_results, run

from msgnav_replay.dataset import Dataset, DatasetError, NavMap
from msgnav_replay.dataset.build import StationGraph
from msgnav_replay.dataset.build._stations import add_stations
from msgnav_replay.dataset.sources.hm3d import (
    PackedTextures,
    TexturedMesh,
    TextureShading,
    read_glb,
    shade_rgb,
    storeys,
)

HASH = "TEEsavR23oF"
FLOOR0, FLOOR1 = f"{HASH}-floor0", f"{HASH}-floor1"
SIZE = "96x72"


def import_goat(inputs: Path, out: Path, *options: str | Path):
    return run(
        "datasets", "import", "goat-hm3d", "--scenes", inputs / "scene_datasets",
        "--episodes", inputs / "goat_bench" / "hm3d" / "v1", out, *options,
    )  # fmt: skip


def write_inputs(root: Path, *, upper_floor: bool, content: dict) -> Path:
    """HM3D's ``scene_datasets/hm3d/val/00800-<hash>/``, GOAT-Bench's ``goat_bench/hm3d/v1/val_unseen/``."""
    write_two_room_scene(root / "scene_datasets" / "hm3d" / "val" / f"00800-{HASH}", upper_floor=upper_floor)
    write_goat_split(root / "goat_bench" / "hm3d" / "v1", "val_unseen", {HASH: content})
    return root


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    return write_inputs(tmp_path_factory.mktemp("goat"), upper_floor=True, content=goat_import_content())


@pytest.fixture(scope="module")
def imported(inputs, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("imported") / "dataset"
    result = import_goat(inputs, out, "--size", SIZE)
    assert result.exit_code == 0, result.output
    return out, result.output


def episode(dataset: Dataset, episode_id: str):
    return next(e for e in dataset.episodes if e.episode_id == episode_id)


def test_import_validates_and_summarises_what_it_kept_and_dropped(imported):
    out, output = imported
    validation = run("datasets", "validate", out)
    assert validation.exit_code == 0, validation.output
    # Four episodes: #2 has a 60-word description (dropped whole, as goat-bench does). Of the 3 + 6 + 4
    # subtasks of #0, #1 and #3 the import keeps 3 + 3 + 3: #1 loses the mini fridge's description (null
    # text), the mini fridge as an object goal (no view points) and the bed (upstairs), #3 the refrigerator
    # (downstairs). Kept: object 4 (fridge, plant, bed, clock), description 2 (plant, fridge), image 3.
    assert "scenes    2" in output and "episodes  3" in output
    assert "subtasks  9 (object 4, description 2, image 3)" in output
    assert "1 episodes dropped: a description has more than 55 words (goat-bench drops them)" in output
    assert "1 subtasks dropped: its description text is null" in output
    assert "1 subtasks dropped: its goals have no view points" in output
    assert "2 subtasks dropped: its view points are on another floor than the episode's start" in output
    # The fridge's view point 0.1 m from a wall (closer than the agent's 0.17 m radius) is snapped onto the
    # nav map once in each of the 4 kept subtasks that target the fridge.
    # It moves from (0.1, 3.0) to (0.275, 2.975) (see below): sqrt(0.175^2 + 0.025^2) = 0.18 m.
    assert f"{FLOOR0}: 4 goal viewpoints moved onto the nav map (at most 0.18 m)" in output
    # The 6 cm alarm clock covers at most 11 pixels of a 96 x 72 view, under the 0.2 % (13.8 pixels) that
    # makes a station see it well: its route ends at the station nearest one of its view points.
    assert f"{FLOOR1}: 1 subtasks whose targets no station's views show well: routed to the station" in output


def test_each_storey_is_a_scene_with_its_own_floor_and_episodes(imported):
    out, _ = imported
    dataset = Dataset(out)
    assert dataset.info.scenes == (FLOOR0, FLOOR1)
    assert dataset.info.camera_height == 1.31 and dataset.info.success_distance == 0.25
    assert dataset.scene(FLOOR0).navmap.floor_y == pytest.approx(0.0, abs=1e-6)
    assert dataset.scene(FLOOR1).navmap.floor_y == pytest.approx(UPPER_FLOOR_Y, abs=1e-6)
    # Episode ids are <hash>-<index in the file> (goat-bench replaces episode_id by the index).
    assert [(e.episode_id, e.scene) for e in dataset.episodes] == [
        (f"{HASH}-0", FLOOR0), (f"{HASH}-1", FLOOR0), (f"{HASH}-3", FLOOR1)
    ]  # fmt: skip
    goals = [[(s.goal.type, s.goal.category) for s in e.subtasks] for e in dataset.episodes]
    assert goals == [
        [("object", "refrigerator"), ("description", "plant"), ("image", "refrigerator")],
        [("object", "plant"), ("description", "refrigerator"), ("image", "refrigerator")],
        [("object", "bed"), ("image", "bed"), ("object", "alarm clock")],
    ]
    fridge_text = goat_content()["goals"][f"{HASH}.basis.glb_refrigerator"][0]["lang_desc"]
    assert episode(dataset, f"{HASH}-1").subtasks[1].goal.text == fridge_text


def test_start_is_a_station_whose_views_centre_on_its_heading(imported):
    out, _ = imported
    dataset = Dataset(out)
    for episode_id, scene_id, start in (
        (f"{HASH}-0", FLOOR0, (2.0, 0.0, 1.0)),
        (f"{HASH}-3", FLOOR1, (6.0, 2.5, 2.0)),
    ):
        scene = dataset.scene(scene_id)
        station = scene.stations[episode(dataset, episode_id).start_station]
        np.testing.assert_allclose(station.position, start, atol=1e-9)
        assert station.neighbors  # linked to the grid
        views = sorted(scene.frames_by_station[station.station_id], key=lambda f: f.frame_id)
        middle = views[3].pose
        # start_rotation yaw_quaternion(90) turns Habitat's forward (0, 0, -1) into (-1, 0, 0): the middle
        # view looks along -x, pitched down 30 degrees: (-cos 30, -sin 30, 0); the camera is 1.31 m above
        # the floor.
        np.testing.assert_allclose(middle[:3, 2], [-np.sqrt(3) / 2, -0.5, 0.0], atol=1e-6)
        np.testing.assert_allclose(middle[:3, 3], np.add(start, (0.0, 1.31, 0.0)), atol=1e-6)
        assert len(views) == 7


def test_objects_carry_goat_categories_and_descriptions_in_the_y_up_world(imported):
    out, _ = imported
    objects = Dataset(out).scene(FLOOR0).objects
    # Every instance painted on the mesh: the mini fridge (31) is listed in semantic.txt but painted nowhere.
    assert sorted(objects) == [1, 14, 20, 40, 41]
    fridge = objects[14]
    # GOAT's mapped category, not semantic.txt's raw "fridge"; its box is the fridge's, its text the goal's.
    assert fridge.category == "refrigerator" and fridge.room is None
    np.testing.assert_allclose(fridge.bbox_min, FRIDGE_LO, atol=1e-6)
    np.testing.assert_allclose(fridge.center, [0.55, 0.9, 3.55], atol=1e-6)
    assert fridge.description == goat_content()["goals"][f"{HASH}.basis.glb_refrigerator"][0]["lang_desc"]
    assert (objects[20].category, objects[40].category, objects[1].category) == ("plant", "bed", "wall")


def test_goal_viewpoints_are_the_view_points_on_the_nav_map(imported):
    out, _ = imported
    dataset = Dataset(out)
    content = goat_import_content()["goals"]
    fridge_points = [
        vp["agent_state"]["position"] for vp in content[f"{HASH}.basis.glb_refrigerator"][0]["view_points"]
    ]
    subtask = episode(dataset, f"{HASH}-0").subtasks[0]
    navmap = dataset.scene(FLOOR0).navmap
    # The object goal's targets: every refrigerator (the mini fridge, its child category, has no view
    # points). All but the last view point carry over exactly. The last, 0.1 m from the wall x = 0, moves to
    # the nearest navigable cell centre: the map starts at x = -0.25 with 5 cm cells, the wall blocks the
    # cell [0, 0.05) (column 5), and a free cell needs EDT * 0.05 - 0.05 sqrt(2) / 2 >= 0.17, EDT >= 4.11:
    # column 10, centre -0.25 + 10.5 * 0.05 = 0.275.
    assert subtask.target_ids == (14,)
    assert len(subtask.viewpoints) == len(fridge_points)
    np.testing.assert_allclose(subtask.viewpoints[:-1], fridge_points[:-1], atol=1e-9)
    moved = subtask.viewpoints[-1]
    assert navmap.is_navigable(moved[None, [0, 2]]).all()
    assert moved[0] == pytest.approx(0.275) and abs(moved[2] - OFF_MAP_VIEW_POINT[2]) <= 0.05
    bed = episode(dataset, f"{HASH}-3").subtasks[0]
    assert bed.target_ids == (40,) and (bed.viewpoints[:, 1] == UPPER_FLOOR_Y).all()


def test_image_goals_are_rendered_from_the_goal_cameras(imported):
    out, _ = imported
    dataset = Dataset(out)
    pictures = {
        e.episode_id: [dataset.load_goal_image(s.goal) for s in e.subtasks if s.goal.type == "image"]
        for e in dataset.episodes
    }
    # image_dimensions are [height, width]: [48, 64], [49, 65] (the fridge's goals 0 and 1), [40, 56].
    assert [p.shape for p in pictures[f"{HASH}-0"] + pictures[f"{HASH}-1"] + pictures[f"{HASH}-3"]] == [
        (48, 64, 3), (49, 65, 3), (40, 56, 3)
    ]  # fmt: skip
    # The bed picture's optical axis from (5, 3.81, 1.75), (-cos 30, -sin 30, 0), meets the bed's +x face
    # x = 3.5 after t = 1.5 / cos 30 = 1.732, at height 3.81 - 0.866 = 2.94 (the bed spans 2.5..3.1): the
    # centre pixel shows the bed's flat colour (JPEG moves it by a few levels).
    assert BED_PICTURE_POSITION == [5.0, 3.81, 1.75]
    centre = pictures[f"{HASH}-3"][0][20, 28].astype(int)
    assert np.abs(centre - BED_RGB).max() <= 12


def test_routes_chain_over_the_nav_graph_to_a_station_that_sees_a_target(imported):
    out, _ = imported
    dataset = Dataset(out)
    for e in dataset.episodes:
        scene = dataset.scene(e.scene)
        current = e.start_station
        for subtask in e.subtasks:
            assert subtask.route[0] == current
            for a, b in zip(subtask.route, subtask.route[1:], strict=False):
                assert b in scene.stations[a].neighbors
            last = subtask.route[-1]
            views = [scene.load_frame(f.frame_id) for f in scene.frames_by_station[last]]
            shown = max(int(np.isin(view.instances, subtask.target_ids).sum()) for view in views)
            if subtask.goal.category == "alarm clock":
                # No station sees it well: the route ends at the station nearest a view point.
                distance = np.linalg.norm(subtask.viewpoints - scene.stations[last].position, axis=1).min()
                assert distance == min(
                    np.linalg.norm(subtask.viewpoints - s.position, axis=1).min()
                    for s in scene.stations.values()
                )
            else:
                assert shown >= 0.002 * 96 * 72  # station_sight_fraction of the view's pixels
            current = last


@pytest.mark.parametrize("mode", ["route", pytest.param("explore", marks=pytest.mark.slow)])
def test_oracle_finds_every_target_it_can_see(imported, tmp_path, mode):
    out, _ = imported
    results = oracle_results(out, tmp_path / mode, mode)
    # 9 subtasks on two storeys, SR = 8 / 9 in both modes. Each target but one is seen along the planned
    # route (route mode) or found by exploring, named and verified, and VVD's viewpoint (0.5 or 0.75 m from
    # the target's centre) lies within 0.25 m of one of GOAT's view points, laid out every 0.1 m as OVON
    # does. The 6 cm alarm clock shows on at most 11 pixels of a view, under the perception's 60-pixel
    # masks: never detected, never chosen, the subtask ends unstopped (route exhausted, or the step budget).
    assert len(results) == 9
    assert [r["goal_category"] for r in results if not r["success"]] == ["alarm clock"]
    assert all(r["target_chosen"] and r["stopped"] for r in results if r["goal_category"] != "alarm clock")
    clock = next(r for r in results if r["goal_category"] == "alarm clock")
    assert not clock["target_seen"] and not clock["stopped"]


# ---------------------------------------------------------------- one storey, determinism, bad input


@pytest.fixture(scope="module")
def small_inputs(tmp_path_factory) -> Path:
    """The two rooms without the upper floor and ``goat_content``'s one episode."""
    return write_inputs(tmp_path_factory.mktemp("goat_small"), upper_floor=False, content=goat_content())


def test_one_storey_scene_keeps_its_hash_and_same_inputs_give_identical_files(small_inputs, tmp_path):
    files = []
    for name in ("a", "b"):
        result = import_goat(
            small_inputs, tmp_path / name, "--size", "48x36", "--scenes-only", f"00800-{HASH}"
        )
        assert result.exit_code == 0, result.output
        root = tmp_path / name
        files.append(
            {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
        )
    assert files[0] == files[1]
    assert Dataset(tmp_path / "a").info.scenes == (HASH,)


@pytest.fixture
def inputs_copy(small_inputs, tmp_path) -> Path:
    """A fresh copy of the small inputs, to break."""
    return Path(shutil.copytree(small_inputs, tmp_path / "inputs"))


def scene_folder(root: Path) -> Path:
    return root / "scene_datasets" / "hm3d" / "val" / f"00800-{HASH}"


def content_file(root: Path) -> Path:
    return root / "goat_bench" / "hm3d" / "v1" / "val_unseen" / "content" / f"{HASH}.json.gz"


def test_missing_semantic_table_fails_naming_it(inputs_copy, tmp_path):
    (scene_folder(inputs_copy) / f"{HASH}.semantic.txt").unlink()
    out = tmp_path / "out"
    assert_fails_cleanly(
        import_goat(inputs_copy, out), out, f"{HASH}.semantic.txt", "missing", "HM3D-Sem v0.2"
    )


def test_truncated_render_mesh_fails_after_staging_and_leaves_nothing(inputs_copy, tmp_path):
    glb = scene_folder(inputs_copy) / f"{HASH}.glb"
    glb.write_bytes(glb.read_bytes()[:-200])
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs_copy, out), out, f"{HASH}.glb")


def test_episode_file_that_is_not_gzip_fails_naming_it(inputs_copy, tmp_path):
    content_file(inputs_copy).write_text("{}")
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs_copy, out), out, f"content/{HASH}.json.gz", "not a gzip")


def test_target_missing_from_the_semantic_table_fails_naming_the_episode_file(inputs_copy, tmp_path):
    table = scene_folder(inputs_copy) / f"{HASH}.semantic.txt"
    table.write_text(table.read_text().replace('14,23694C,"fridge",1\n', ""))
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs_copy, out), out, f"{HASH}.json.gz", "'fridge_14' is instance 14")


def test_unknown_scene_and_missing_scene_folder_fail_naming_them(inputs_copy, tmp_path):
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs_copy, out, "--scenes-only", "XYZ"), out, "no episodes", "XYZ")
    shutil.rmtree(scene_folder(inputs_copy))
    assert_fails_cleanly(import_goat(inputs_copy, out), out, f"no {HASH}.glb or {HASH}.basis.glb")


def test_scene_given_only_as_basis_glb_explains_the_glb_download(inputs_copy, tmp_path):
    folder = scene_folder(inputs_copy)
    (folder / f"{HASH}.glb").unlink()
    writer = GlbWriter()
    writer.node(mesh=writer.mesh([{"positions": np.eye(3), "triangles": [[0, 1, 2]]}]))
    writer.write(folder / f"{HASH}.basis.glb", extensions_required=("KHR_texture_basisu",))
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs_copy, out), out, f"{HASH}.basis.glb", "Basis Universal")


# ---------------------------------------------------------------- the parts


def test_storeys_split_start_heights_at_gaps_over_one_metre():
    # Sorted: 0.0, 0.02, 0.1 | 2.9, 3.0 (2.9 - 0.1 = 2.8 > 1.0); each storey's indices in ascending order.
    groups = storeys(np.array([0.02, 2.9, 0.0, 3.0, 0.1]))
    assert [g.tolist() for g in groups] == [[0, 2, 4], [1, 3]]


def test_given_positions_join_the_station_graph_or_are_left_out():
    # A 6 m x 1 m free strip (cells of 0.1 m), and one station at (0.5, 0.5).
    navmap = NavMap(np.ones((10, 60), dtype=bool), np.array([0.0, 0.0]), 0.1, 0.0)
    graph = StationGraph(np.array([[0.5, 0.0, 0.5]]), ((),), (None,))
    added = add_stations(
        graph,
        np.array([[1.45, 0.55], [0.5, 0.5], [1.45, 1.3], [5.45, 0.55]]),
        np.array([90.0, 0.0, 0.0, 0.0]),
        navmap,
        1.0,
        lambda x, z: None,
    )
    # (1.45, 0.55): 0.95 m from station 0 (<= 1.5 spacings): new station 1 facing 90, linked to 0.
    # (0.5, 0.5): within a centimetre of station 0: station 0 itself.
    # (1.45, 1.3): off the map (z >= 1), moved to the nearest cell centre (1.45, 0.95): station 2, linked to
    # both 0 (1.0 m) and 1 (0.4 m). (5.45, 0.55): 4 m from the nearest station (> 2.5 spacings): left out.
    assert added.station == (1, 0, 2, None)
    assert added.snapped == 1 and added.snap_distance == pytest.approx(0.35)
    assert added.graph.neighbors == ((1, 2), (0, 2), (0, 1))
    np.testing.assert_allclose(added.graph.positions[2], [1.45, 0.0, 0.95])
    np.testing.assert_allclose(added.graph.headings, [0.0, 90.0, 0.0])


def test_fast_bilinear_shading_matches_the_exact_lookup_within_its_weight_steps():
    # One triangle with UVs far outside [0, 1] (REPEAT wraps them) on a 16 x 12 noise texture.
    rng = np.random.default_rng(0)
    texels = rng.integers(0, 256, (16 * 12, 3), dtype=np.uint8)
    mesh = TexturedMesh(
        vertices=np.eye(3, dtype=np.float32),
        triangles=np.array([[0, 1, 2]], dtype=np.uint32),
        uvs=np.array([[-1.3, 0.2], [2.7, -0.9], [0.4, 3.1]], dtype=np.float32),
        vertex_colours=np.zeros((3, 3), dtype=np.uint8),
        triangle_texture=np.array([0], dtype=np.int32),
        textures=PackedTextures(texels, np.array([0]), np.array([16]), np.array([12])),
    )
    barycentric = rng.random((2000, 2)).astype(np.float32) / 2.0
    triangle = np.where(np.arange(2000) % 10 == 0, 1, 0)  # every tenth ray a miss (the triangle count)
    fast = TextureShading(mesh).shade(SimpleNamespace(triangle=triangle, barycentric=barycentric))
    exact = shade_rgb(mesh, triangle, barycentric, "bilinear")
    # remap places a sample within 1/64 texel of the exact position: a colour can move by at most 255 / 64
    # (about 4) levels between two neighbouring texels, plus one of rounding.
    difference = np.abs(fast.astype(int) - exact)
    assert difference.max() <= 5 and difference.mean() < 1.0
    assert (fast[triangle == 1] == 0).all()


def test_texture_too_large_to_sample_is_refused_naming_it(tmp_path):
    writer = GlbWriter()
    texture = writer.texture(np.zeros((1, 32767, 3), dtype=np.uint8))
    primitive = {
        "positions": np.eye(3),
        "triangles": [[0, 1, 2]],
        "uvs": np.zeros((3, 2)),
        "material": writer.material(texture),
    }
    writer.node(mesh=writer.mesh([primitive]))
    path = writer.write(tmp_path / "huge.glb")
    with pytest.raises(DatasetError, match=r"32767x1, more than 32766 texels a side") as error:
        read_glb(path)
    assert error.value.field == "textures[0]"
