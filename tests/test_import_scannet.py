"""``datasets import scannet`` on tiny scans written in ScanNet's real layout (``_scannet_scan``): the result
validates, its frames, poses, intrinsics and objects are the scan's, a scan folder holding only its
downloaded ``.sens`` gives the same dataset as its SensReader export, bad input fails in one line with
nothing left behind, and ``local/oracle`` finds its targets in route and explore mode."""

from __future__ import annotations

import json
import shutil
import struct
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from _cluttered_scan import REACHABLE_CHAIR, UNREACHABLE_CHAIR, write_cluttered_scan
from _import_checks import assert_fails_cleanly, oracle_results, run
from _scannet_scan import (
    CABINET_CENTRE,
    DEPTH_K,
    DEPTH_SIZE,
    FRAMES,
    IMU_FRAMES,
    LABEL_MAP_ROWS,
    LOST_FRAME,
    OBJECTS,
    SCAN_ID,
    room_mesh,
    trajectory,
    write_ply,
    write_scan,
)

from msgnav_replay.dataset import Dataset
from msgnav_replay.dataset.build import SceneMesh, VertexColourShading, render
from msgnav_replay.dataset.build._render import Camera
from msgnav_replay.dataset.build._source import SourceError
from msgnav_replay.dataset.sources.scannet._frames import (
    Export,
    FrameConverter,
    InstanceExport,
    output_intrinsics,
)
from msgnav_replay.dataset.sources.scannet._meta import pose_problem, room_of_scene_type
from msgnav_replay.dataset.sources.scannet._ply import read_ply
from msgnav_replay.dataset.sources.scannet._scan import open_scan, seen_from_behind
from msgnav_replay.dataset.sources.scannet._sens import read_sens

SCANNET200 = set(
    (Path(__file__).parents[1] / "msgnav_replay/data/scannet200_classes.txt").read_text().splitlines()
)


def import_scannet(scans: Path, out: Path, *options: str | Path):
    return run("datasets", "import", "scannet", scans, out, *options)


@pytest.fixture(scope="module")
def scans(tmp_path_factory) -> Path:
    """A folder of scans holding the python-layout scan with instance-filt, and the label map beside it."""
    root = tmp_path_factory.mktemp("scannet") / "scans"
    write_scan(root)
    return root


@pytest.fixture(scope="module")
def imported(scans, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("imported") / "dataset"
    result = import_scannet(scans, out, "--label-map", scans / "scannetv2-labels.combined.tsv")
    assert result.exit_code == 0, result.output
    return out, result.output


def test_import_validates_and_summarises_what_it_wrote(imported):
    out, output = imported
    validation = run("datasets", "validate", out)
    assert validation.exit_code == 0, validation.output
    # 24 exported frames, frame 5 lost tracking (-inf): 23 written, 1 skipped with its reason.
    assert "frames    23 (skipped: 1 invalid pose (-inf/NaN, lost tracking))" in output
    assert "1 label(s) not in the label map kept as annotated: fish tank" in output
    assert "scenes    1" in output and "objects   8" in output


def test_the_same_import_run_again_keeps_the_converted_scan(scans, imported):
    out, output = imported
    files = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    again = import_scannet(scans, out, "--label-map", scans / "scannetv2-labels.combined.tsv")
    assert again.exit_code == 0, again.output
    assert "  kept      1 converted before: scene0042_00" in again.output.splitlines()
    assert "scene0042_00: 8 objects" in again.output and "(kept: converted before)" in again.output
    assert {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == files
    # Other settings: the scan would be converted again, which needs --overwrite.
    other = import_scannet(scans, out, "--label-map", scans / "scannetv2-labels.combined.tsv", "--seed", "3")
    assert other.exit_code == 2 and "use overwrite" in other.output


def test_frames_are_the_valid_ones_numbered_as_exported_with_y_up_poses(imported):
    out, _ = imported
    scene = Dataset(out).scene(SCAN_ID)
    assert sorted(scene.frames) == [i for i in range(FRAMES) if i != LOST_FRAME]
    assert scene.frames[10].rgb == "rgb/000010.jpg" and scene.frames[2].depth == "depth/000002.png"
    # The scan stores poses z-up in its raw frame (A^-1 of the aligned one); converted back they are the
    # y-up poses the frames were taken from: axisAlignment applied to poses as to the mesh.
    for frame_id, record in scene.frames.items():
        assert np.abs(record.pose - trajectory()[frame_id]).max() < 1e-4
    # Native size: the depth camera's intrinsics, unscaled.
    record = scene.frames[0]
    assert (record.width, record.height) == DEPTH_SIZE and record.depth_scale == 1000.0
    assert np.allclose([record.fx, record.fy, record.cx, record.cy], DEPTH_K)


def test_objects_come_from_the_annotation_in_the_y_up_world(imported):
    out, _ = imported
    dataset = Dataset(out)
    objects = dataset.scene(SCAN_ID).objects
    # objectId k is instance k + 1; 'kitchen cabinets' (objectId 4) maps to the ScanNet-200 name.
    cabinet = objects[5]
    assert cabinet.category == "kitchen cabinet" and cabinet.room == "kitchen"  # sceneType 'Kitchen'
    assert np.abs(cabinet.center - CABINET_CENTRE).max() < 1e-4
    assert np.abs(cabinet.bbox_min - (3.4, 0.0, 0.05)).max() < 1e-4
    assert {o.category for o in objects.values()} == {
        "wall", "floor", "table", "chair", "kitchen cabinet", "fish tank", "trash can", "object"
    }  # fmt: skip
    assert sorted(objects) == list(range(1, 9))  # the unannotated box is no object
    targets = {t for e in dataset.episodes for s in e.subtasks for t in s.target_ids}
    assert targets and not targets & {1, 2, 8}  # wall, floor and the unnamed 'object' are never goals


def test_routes_replay_the_recording_in_order(imported):
    out, _ = imported
    dataset = Dataset(out)
    scene = dataset.scene(SCAN_ID)
    # Stations are numbered in recorded order: each holds consecutive frames, later stations later ones.
    first_frames = [min(f.frame_id for f in scene.frames_by_station[s]) for s in sorted(scene.stations)]
    assert first_frames == sorted(first_frames) and first_frames[0] == 0
    for station_id in scene.stations:
        assert station_id + 1 not in scene.stations or station_id + 1 in scene.stations[station_id].neighbors
    for episode in dataset.episodes:
        for subtask in episode.subtasks:
            steps = np.diff(subtask.route)
            assert len(steps) == 0 or (steps == steps[0]).all() and abs(steps[0]) == 1


def test_instances_come_from_instance_filt_by_nearest_neighbour(imported):
    out, _ = imported
    scene = Dataset(out).scene(SCAN_ID)
    vertices, colours, faces, _, face_instance = room_mesh()
    mesh = SceneMesh.build(
        vertices, faces, face_instance, VertexColourShading(colours, faces.astype(np.uint32))
    )
    agree = []
    for frame_id in (0, 10, 20):
        frame = scene.load_frame(frame_id)
        record = frame.record
        camera = Camera(record.pose, record.fx, record.fy, record.cx, record.cy, record.width, record.height)
        direct = render(mesh, camera, 20.0)
        # Nearest neighbour only: every id in the image is an annotated instance, no blend of two ids.
        assert set(np.unique(frame.instances)) <= set(scene.objects) | {0}
        agree.append((frame.instances == direct.instances).mean())
        # Colour is registered to the depth camera: it matches the mesh rendered with the output camera
        # (JPEG and resampling leave a few levels) and depth is the depth PNG's millimetres.
        assert np.abs(frame.rgb.astype(int) - direct.rgb).mean() < 6.0
        assert np.abs(frame.depth - direct.depth_mm / 1000.0).max() < 0.002
    # The export is at colour resolution: resampled to the depth camera it differs only along edges.
    assert min(agree) > 0.97


def test_label_map_category_column_holds_the_scannet200_names():
    # raw_category is what aggregation.json's labels hold; category is the normalised name ScanNet-200 uses.
    rows = [row.split("\t") for row in LABEL_MAP_ROWS]
    assert all(category in SCANNET200 for _, _, category, *_ in rows)
    assert "kitchen cabinets" not in SCANNET200


def test_cpp_layout_without_2d_export_or_label_map_converts_at_another_size(tmp_path, imported):
    write_scan(tmp_path / "scans", layout="cpp", instance_filt=False, label_map=False)
    out = tmp_path / "out"
    result = import_scannet(
        tmp_path / "scans", out, "--size", "80x60", "--episodes-per-scene", "1", "--goal-images", "render"
    )
    assert result.exit_code == 0, result.output
    assert run("datasets", "validate", out).exit_code == 0
    assert "no label map (--label-map): categories are the raw annotation labels" in result.output
    assert "instance images of 23 frames rendered from the mesh" in result.output
    scene = Dataset(out).scene(SCAN_ID)
    assert {o.category for o in scene.objects.values()} >= {"kitchen cabinets", "fish tank"}
    # 160x120 -> 80x60, with _info.txt's 6 significant digits (as std::ostream prints floats):
    # f' = f / 2 = 144.468 / 2 = 72.234; c' = (c + 0.5) / 2 - 0.5 = (79.5 + 0.5) / 2 - 0.5 = 39.5, cy' = 29.5.
    record = scene.frames[0]
    assert (record.width, record.height) == (80, 60)
    assert (record.fx, record.fy, record.cx, record.cy) == pytest.approx((72.234, 72.234, 39.5, 29.5))
    # The 16-bit PGM (bytes swapped) holds the same millimetres as the python layout's PNG: depth resampled
    # by nearest neighbour from 160x120 keeps the pixels (2 k + 1, 2 j + 1).
    python_depth = cv2.imread(
        str(imported[0] / "scenes" / SCAN_ID / "depth" / "000010.png"), cv2.IMREAD_UNCHANGED
    )
    cpp_depth = cv2.imread(str(out / "scenes" / SCAN_ID / "depth" / "000010.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(cpp_depth, python_depth[1::2, 1::2])
    # Image goals rendered from the mesh with its vertex colours: the target's colour covers part of the
    # picture (the scan's colours are flat per object; JPEG moves them by a few levels).
    dataset = Dataset(out)
    colour_of = {label: rgb for label, _, _, rgb in OBJECTS}
    image_goals = [s.goal for e in dataset.episodes for s in e.subtasks if s.goal.type == "image"]
    assert image_goals
    for goal in image_goals:
        picture = dataset.load_goal_image(goal).astype(int)
        assert picture.shape == (60, 80, 3)
        assert (np.abs(picture - colour_of[goal.category]).max(axis=-1) <= 12).mean() > 0.02


def test_same_seed_gives_identical_files(scans, tmp_path):
    files = []
    for name in ("a", "b"):
        result = import_scannet(
            scans, tmp_path / name, "--size", "80x60", "--episodes-per-scene", "2", "--seed", "3"
        )
        assert result.exit_code == 0, result.output
        root = tmp_path / name
        files.append(
            {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
        )
    assert files[0] == files[1]


# ---------------------------------------------------------------- bad input


@pytest.fixture
def scan_copy(scans, tmp_path) -> Path:
    """A fresh copy of the scans folder, to break."""
    return Path(shutil.copytree(scans, tmp_path / "scans"))


def test_missing_annotation_file_fails_naming_it(scan_copy, tmp_path):
    (scan_copy / SCAN_ID / f"{SCAN_ID}_vh_clean_2.0.010000.segs.json").unlink()
    out = tmp_path / "out"
    assert_fails_cleanly(import_scannet(scan_copy, out), out, "segs.json", "missing")


def test_truncated_mesh_fails_after_staging_and_leaves_nothing(scan_copy, tmp_path):
    ply = scan_copy / SCAN_ID / f"{SCAN_ID}_vh_clean_2.ply"
    ply.write_bytes(ply.read_bytes()[:-100])
    out = tmp_path / "out"
    assert_fails_cleanly(import_scannet(scan_copy, out), out, "_vh_clean_2.ply", "truncated")


def test_malformed_pose_fails_naming_the_file(scan_copy, tmp_path):
    (scan_copy / SCAN_ID / "pose" / "3.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n")
    out = tmp_path / "out"
    assert_fails_cleanly(
        import_scannet(scan_copy, out), out, "pose/3.txt", "expected 16 numbers (a 4x4 matrix), got 15"
    )


def test_partial_export_fails_naming_the_missing_file(scan_copy, tmp_path):
    (scan_copy / SCAN_ID / "depth" / "7.png").unlink()
    out = tmp_path / "out"
    assert_fails_cleanly(import_scannet(scan_copy, out), out, "depth/7.png", "missing")


def test_scan_without_exported_frames_names_both_layouts(scan_copy, tmp_path):
    for name in ("color", "depth", "pose", "intrinsic"):
        shutil.rmtree(scan_copy / SCAN_ID / name)
    out = tmp_path / "out"
    assert_fails_cleanly(
        import_scannet(scan_copy, out),
        out,
        "no recorded frames",
        "<scan id>.sens",
        "_info.txt",
        "color/N.jpg",
    )


def test_label_map_without_its_columns_fails_naming_it(scan_copy, tmp_path):
    bad = scan_copy / "labels.tsv"
    bad.write_text("id\tname\n1\twall\n")
    out = tmp_path / "out"
    assert_fails_cleanly(
        import_scannet(scan_copy, out, "--label-map", bad), out, "labels.tsv", "raw_category, category"
    )


def test_unknown_scan_id_fails_naming_it(scans, tmp_path):
    out = tmp_path / "out"
    assert_fails_cleanly(
        import_scannet(scans, out, "--scans", "scene9999_00"), out, "scene9999_00", "no such scan"
    )


# ---------------------------------------------------------------- the downloaded .sens

SENS_OPTIONS = ("--episodes-per-scene", "2", "--seed", "1")


@pytest.fixture(scope="module")
def sens_scans(tmp_path_factory) -> Path:
    """A scan folder as downloaded: ``scene0042_00.sens`` beside the mesh, segs, aggregation and meta."""
    root = tmp_path_factory.mktemp("scannet-sens") / "scans"
    write_scan(root, layout="sens")
    return root


@pytest.fixture(scope="module")
def sens_imported(sens_scans, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("sens-imported") / "dataset"
    result = import_scannet(sens_scans, out, *SENS_OPTIONS)
    assert result.exit_code == 0, result.output
    return out, result.output


def test_scan_folder_with_only_its_sens_converts(sens_scans, sens_imported):
    assert sorted(p.name for p in (sens_scans / SCAN_ID).iterdir()) == sorted(
        f"{SCAN_ID}{suffix}"
        for suffix in (
            ".sens",
            ".txt",
            ".aggregation.json",
            "_vh_clean_2.ply",
            "_vh_clean_2.0.010000.segs.json",
        )
    )
    out, output = sens_imported
    assert run("datasets", "validate", out).exit_code == 0
    # 24 frames in the stream (then 3 IMU frames), frame 5 with an all -inf camera_to_world: 23 written.
    assert "frames    23 (skipped: 1 invalid pose (-inf/NaN, lost tracking))" in output
    scene = Dataset(out).scene(SCAN_ID)
    assert sorted(scene.frames) == [i for i in range(FRAMES) if i != LOST_FRAME]
    # Intrinsics: the header's float32 intrinsic_depth at native size, fx = float32(577.870605 / 4).
    record = scene.frames[0]
    assert (record.width, record.height) == DEPTH_SIZE and record.depth_scale == 1000.0
    assert (record.fx, record.fy, record.cx, record.cy) == (
        float(np.float32(577.870605 / 4)), float(np.float32(577.870605 / 4)), 79.5, 59.5
    )  # fmt: skip
    # Poses: float32 camera_to_world in the raw z-up frame, back in the y-up world within float32 rounding.
    for frame_id in (0, 10, FRAMES - 1):
        assert np.abs(scene.frames[frame_id].pose - trajectory()[frame_id]).max() < 1e-4
    # Depth at pixel (u, v) = (80, 60) of frame 0: the camera 1.4 m up at (0.6, 0.6) looks 20 degrees down
    # at the room's middle; the ray d = ((u - cx) / fx, (v - cy) / fy, 1) = (0.5 / fx, 0.5 / fy, 1) drops
    # sin 20 + cos 20 * 0.5 / fy = 0.342020 + 0.939693 * 0.003461 = 0.345272 per metre of z-depth (the
    # camera's x axis is level), so it meets the table top (y = 0.75, x [1.5, 2.5], z [1.2, 1.8]) at z-depth
    # 0.65 / 0.345272 = 1.8826 m.
    pose = trajectory()[0]
    ray = pose[:3, :3] @ np.array([(80 - 79.5) / record.fx, (60 - 59.5) / record.fy, 1.0])
    z = (1.4 - 0.75) / -ray[1]
    hit = pose[:3, 3] + z * ray
    assert 1.5 < hit[0] < 2.5 and 1.2 < hit[2] < 1.8 and z == pytest.approx(1.8826, abs=1e-4)
    assert scene.load_frame(0).depth[60, 80] == pytest.approx(z, abs=1e-3)


def test_sens_gives_the_same_dataset_as_its_python_export(sens_imported, tmp_path):
    write_scan(tmp_path / "scans", instance_filt=False)
    out = tmp_path / "out"
    result = import_scannet(tmp_path / "scans", out, *SENS_OPTIONS)
    assert result.exit_code == 0, result.output
    exported, streamed = Dataset(out).scene(SCAN_ID), Dataset(sens_imported[0]).scene(SCAN_ID)
    assert sorted(streamed.frames) == sorted(exported.frames)
    for frame_id, record in exported.frames.items():
        other = streamed.frames[frame_id]
        # The export prints poses and intrinsics '%f' (6 decimals); the .sens holds them as float32.
        assert np.abs(other.pose - record.pose).max() < 1e-5
        assert np.allclose(
            [other.fx, other.fy, other.cx, other.cy], [record.fx, record.fy, record.cx, record.cy]
        )
        a, b = exported.load_frame(frame_id), streamed.load_frame(frame_id)
        # The same JPEG bytes and depth values decoded: the same images.
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
    # And the same objects, nav map, goal images and episodes.
    for name in ("episodes.jsonl", f"scenes/{SCAN_ID}/objects.parquet", f"scenes/{SCAN_ID}/navmap.npz"):
        assert (out / name).read_bytes() == (sens_imported[0] / name).read_bytes()
    goals = sorted(p.relative_to(out) for p in (out / "goals").rglob("*") if p.is_file())
    assert goals and all((out / g).read_bytes() == (sens_imported[0] / g).read_bytes() for g in goals)


def test_sens_frames_decode_to_the_exported_images(sens_scans, tmp_path):
    export = write_scan(tmp_path, instance_filt=False)
    header, frames = read_sens(sens_scans / SCAN_ID / f"{SCAN_ID}.sens")
    assert len(frames) == FRAMES and header.colour_size == (324, 242) and header.depth_shift == 1000.0
    assert np.all(frames[LOST_FRAME].read_pose() == -np.inf)
    for index in (0, LOST_FRAME, FRAMES - 1):
        colour = cv2.cvtColor(cv2.imread(str(export / "color" / f"{index}.jpg")), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(export / "depth" / f"{index}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(frames[index].read_colour(), colour)
        assert np.array_equal(frames[index].read_depth(), depth)
    # --frame-step keeps every 4th frame (frame 5, lost, is left out by the step, not by its pose).
    scan = open_scan(sens_scans / SCAN_ID, frame_step=4)
    assert [f.index for f in scan.frames] == [0, 4, 8, 12, 16, 20]
    assert scan.skipped == {"left out by the frame step": 18}


def test_an_export_beside_the_sens_is_read_instead(sens_scans, tmp_path):
    scan = write_scan(tmp_path, instance_filt=False)
    shutil.copy(sens_scans / SCAN_ID / f"{SCAN_ID}.sens", scan)
    opened = open_scan(scan)
    assert opened.export.layout == "SensReader/python"
    assert f"frames from the SensReader/python export, not from {SCAN_ID}.sens" in opened.notes


def test_a_renamed_sens_is_found_and_two_unnamed_ones_are_refused(sens_scans, tmp_path):
    scan = tmp_path / SCAN_ID
    shutil.copytree(sens_scans / SCAN_ID, scan)
    (scan / f"{SCAN_ID}.sens").rename(scan / "recording.sens")
    assert open_scan(scan).export.source == scan / "recording.sens"
    shutil.copy(scan / "recording.sens", scan / "second.sens")
    with pytest.raises(
        SourceError, match=f"several .sens files \\(recording.sens, second.sens\\) and none is {SCAN_ID}.sens"
    ):
        open_scan(scan)


def _sens_field_offset(data: bytes, field: str) -> int:
    """Byte offset of a header field: version at 0, name length at 4, the name, 4 x 64 bytes of calibration,
    then colour compression and depth compression (int32 each)."""
    (name_length,) = struct.unpack_from("<Q", data, 4)
    return {
        "version": 0,
        "colour compression": 12 + name_length + 256,
        "depth compression": 16 + name_length + 256,
    }[field]


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("version", 3, ("field 'version'", "version 3, only version 4 is read")),
        ("colour compression", 1, ("field 'colour compression'", "1 (png); only 2 (jpeg) is read")),
        (
            "depth compression",
            0,
            ("field 'depth compression'", "0 (raw_ushort); only 1 (zlib_ushort) is read"),
        ),
    ],
)
def test_sens_with_a_bad_header_fails_naming_the_field(sens_scans, tmp_path, field, value, words):
    scans = Path(shutil.copytree(sens_scans, tmp_path / "scans"))
    sens = scans / SCAN_ID / f"{SCAN_ID}.sens"
    data = bytearray(sens.read_bytes())
    struct.pack_into("<i", data, _sens_field_offset(bytes(data), field), value)
    sens.write_bytes(bytes(data))
    out = tmp_path / "out"
    assert_fails_cleanly(import_scannet(scans, out), out, f"{SCAN_ID}.sens", *words)


@pytest.mark.parametrize(
    "cut, words",
    [
        # 100 bytes into the last frame's depth: its byte sizes reach past the end of the file.
        (8 + IMU_FRAMES * 128 + 100, ("truncated: frame 23 of 24 needs",)),
        # 40 bytes into frame 1's header (96 bytes: float32[16] and 4 uint64).
        (None, ("truncated: the file ends in frame 1 of 24",)),
    ],
)
def test_truncated_sens_fails_and_writes_nothing(sens_scans, tmp_path, cut, words):
    scans = Path(shutil.copytree(sens_scans, tmp_path / "scans"))
    sens = scans / SCAN_ID / f"{SCAN_ID}.sens"
    data = sens.read_bytes()
    if cut is None:
        # After the compressions: 4 uint32 sizes, depth_shift, the frame count; frame 0's byte sizes end
        # its 96-byte header.
        frame_0 = _sens_field_offset(data, "depth compression") + 4 + 16 + 4 + 8
        colour_bytes, depth_bytes = struct.unpack_from("<QQ", data, frame_0 + 80)
        end = frame_0 + 96 + colour_bytes + depth_bytes + 40
    else:
        end = len(data) - cut
    sens.write_bytes(data[:end])
    out = tmp_path / "out"
    assert_fails_cleanly(import_scannet(scans, out), out, f"{SCAN_ID}.sens", *words)


# ---------------------------------------------------------------- evaluation


@pytest.mark.parametrize("mode", ["route", pytest.param("explore", marks=pytest.mark.slow)])
def test_oracle_finds_every_target_of_the_imported_scan(imported, tmp_path, mode):
    out, _ = imported
    results = oracle_results(out, tmp_path / mode, mode, "--limit", "2")  # the first two: 4 + 5 subtasks
    # Each target (the fish tank too, outside ScanNet-200, through AVU) is seen along the recorded route or
    # found by exploring, named and verified, and VVD's viewpoint lies within 0.25 m of a goal viewpoint:
    # SR = 9 / 9 in both modes.
    assert len(results) == 9
    assert [r["goal_category"] for r in results if not r["success"]] == []
    assert all(r["target_chosen"] and r["stopped"] for r in results)


# ---------------------------------------------------------------- a cluttered room


@pytest.fixture(scope="module")
def cluttered(tmp_path_factory) -> tuple[Path, str]:
    """The cluttered scan (``_cluttered_scan``) imported with 6 episodes (24 subtasks at seed 0)."""
    scans = write_cluttered_scan(tmp_path_factory.mktemp("cluttered") / "scans").parent
    out = scans.parent / "dataset"
    label_map = scans / "scannetv2-labels.combined.tsv"
    result = import_scannet(scans, out, "--label-map", label_map, "--episodes-per-scene", "6")
    assert result.exit_code == 0, result.output
    return out, result.output


def test_object_goals_of_a_cluttered_room_target_only_reachable_instances(cluttered):
    # Chair B stands in a corner closed off by a bookshelf and a dresser: no goal viewpoint reaches it, so
    # the object goals for 'chair' target chair A alone, and the summary counts the one instance dropped.
    out, output = cluttered
    assert "  dropped   1 object-goal instances without a reachable goal viewpoint" in output.splitlines()
    chair_goals = [
        s
        for e in Dataset(out).episodes
        for s in e.subtasks
        if s.goal.type == "object" and s.goal.category == "chair"
    ]
    assert chair_goals and all(s.target_ids == (REACHABLE_CHAIR,) for s in chair_goals)
    assert all(UNREACHABLE_CHAIR not in s.target_ids for e in Dataset(out).episodes for s in e.subtasks)


def test_oracle_navigates_a_cluttered_room(cluttered, tmp_path):
    # Around the table, the kitchen cabinets and the couch VVD's rings r = 0.5, 0.75 lie in furniture: they
    # widen until a candidate is on the aisle's free strip. Goal: SR >= 0.9 and at most 1 fallback in 8.
    out, _ = cluttered
    results = oracle_results(out, tmp_path / "run", "route")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert len(results) == 24 and summary["vvd"]["decisions"] == 24
    assert summary["overall"]["sr"] >= 0.9
    assert summary["vvd"]["fallbacks"] <= len(results) / 8
    assert summary["vvd"]["widened"] >= 1
    assert summary["vvd"]["widened"] == sum(bool(r["vvd_widened"]) for r in results)
    assert summary["vvd"]["fallbacks"] == sum(r["vvd_fallback"] for r in results)


# ---------------------------------------------------------------- the reader's parts


def test_colour_is_registered_through_the_depth_camera_not_resized():
    # Depth 40x30 (f 20, c (19.5, 14.5)); colour 80x60 (f 40) whose principal point is 5 px right of its
    # centre (44.5 instead of 39.5). Output = depth size. u_c = 40 (u' - 19.5) / 20 + 44.5 = 2 u' + 5.5:
    # a colour edge between columns 44 and 45 (u_c = 44.5) falls at u' = 19.5. Colour is area-shrunk by 2
    # (x' = u' + 2.5 in the shrunk image, whose column 22 averages 44 and 45), so columns <= 18 stay black
    # and >= 21 white; a plain resize would put the edge at (44.5 + 0.5) / 2 - 0.5 = 22.
    export = Export(
        "SensReader/python", (), (40.0, 40.0, 44.5, 29.5), (20.0, 20.0, 19.5, 14.5), 1000.0, Path("scan")
    )
    converter = FrameConverter(export, (80, 60), (40, 30), (40, 30))
    colour = np.zeros((60, 80, 3), dtype=np.uint8)
    colour[:, 45:] = 255
    registered = converter.colour(colour)
    assert registered[:, :19].max() == 0 and registered[:, 21:].min() == 255
    # Instances at colour resolution by nearest neighbour: floor(2 u' + 5.5 + 0.5) >= 45 from u' = 20 on.
    instances = np.where(np.arange(80) >= 45, 2, 1)[None].repeat(60, axis=0).astype(np.uint8)
    resampled = converter.instances(instances)
    assert (resampled[:, :20] == 1).all() and (resampled[:, 20:] == 2).all()
    # Depth: nearest neighbour at the same size is the identity.
    depth = np.arange(1200, dtype=np.uint16).reshape(30, 40)
    assert np.array_equal(converter.depth(depth), depth)
    # Output intrinsics at half the depth size: f / 2, (c + 0.5) / 2 - 0.5.
    assert output_intrinsics(export.depth, (40, 30), (20, 15)) == (10.0, 10.0, 9.5, 7.0)


def test_ply_reader_refuses_ascii_and_faces_that_are_not_triangles(tmp_path):
    ascii_ply = tmp_path / "ascii.ply"
    ascii_ply.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(SourceError, match="expected 'format binary_little_endian'"):
        read_ply(ascii_ply)
    vertices, colours, faces, _, _ = room_mesh()
    quads = tmp_path / "quads.ply"
    write_ply(quads, vertices, colours, faces)
    data = bytearray(quads.read_bytes())
    face_start = len(data) - 13 * len(faces)  # each face: a uchar count and 3 int32
    data[face_start + 13] = 4
    quads.write_bytes(bytes(data))
    with pytest.raises(SourceError, match="face 1 has 4 vertices"):
        read_ply(quads)


@pytest.mark.parametrize(
    "scene_type, room",
    [("Bedroom / Hotel", "bedroom"), ("Living room / Lounge", "living room"), ("Kitchen", "kitchen"),
     ("Copy/Mail Room", "copy room"), ("Apartment", None), ("Misc.", None), (None, None)],
)  # fmt: skip
def test_room_comes_from_the_scene_type_where_it_names_one(scene_type, room):
    assert room_of_scene_type(scene_type) == room


def test_nan_and_non_rigid_poses_are_refused_with_their_reason():
    assert pose_problem(np.full((4, 4), -np.inf)) == "invalid pose (-inf/NaN, lost tracking)"
    nan = np.eye(4)
    nan[0, 3] = np.nan
    assert pose_problem(nan) == "invalid pose (-inf/NaN, lost tracking)"
    assert pose_problem(np.diag([1.0, 1.0, 2.0, 1.0])) == "pose not rigid"
    assert pose_problem(np.diag([1.0, 1.0, -1.0, 1.0])) == "pose not rigid"  # a reflection
    assert pose_problem(np.eye(4)) is None


def test_instance_export_is_read_from_the_zip_as_downloaded(tmp_path):
    image = np.array([[0, 3], [5, 5]], dtype=np.uint8)
    ok, png = cv2.imencode(".png", image)
    with zipfile.ZipFile(tmp_path / f"{SCAN_ID}_2d-instance-filt.zip", "w") as archive:
        archive.writestr("instance-filt/12.png", png.tobytes())
    export = InstanceExport(tmp_path, SCAN_ID)
    assert export.available
    assert np.array_equal(export.read(12), image) and export.read(13) is None


def test_a_mesh_wound_inside_out_is_turned_to_face_its_cameras(scans, tmp_path):
    scan = open_scan(scans / SCAN_ID)
    assert not seen_from_behind(scan.scene_source(DEPTH_SIZE, None, 300.0).mesh, scan.poses)
    write_scan(tmp_path, inside_out=True)
    turned_scan = open_scan(tmp_path / SCAN_ID)
    source = turned_scan.scene_source(DEPTH_SIZE, None, 300.0)
    assert "the mesh was wound inside out (its cameras saw the back of its faces): turned" in source.notes
    assert not seen_from_behind(source.mesh, turned_scan.poses)
