"""Git LFS pointer files in place of the inputs (a clone made without ``git lfs pull``): every reader names
them as such, the importers exit 2 with one line before parsing anything (and before importing their
libraries), and ``datasets validate`` lists the pointers of a dataset folder."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _hm3d_inputs import goat_import_content, write_goat_split, write_two_room_scene
from _import_checks import assert_fails_cleanly, run
from _scannet_scan import SCAN_ID, write_scan
from _tiny_dataset import write_tiny_dataset

from msgnav_replay.dataset import Dataset, LFSPointerError, lfs_pointer_size, reject_lfs_pointer
from msgnav_replay.dataset.sources.scannet._annotation import read_label_map

HASH = "TEEsavR23oF"
OID = "4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393"


def pointer_text(size: int, newline: str = "\n") -> str:
    lines = ["version https://git-lfs.github.com/spec/v1", f"oid sha256:{OID}", f"size {size}", ""]
    return newline.join(lines)


def replace_by_pointer(path: Path, newline: str = "\n") -> int:
    """Put a pointer to ``path``'s content where it is; returns the real size the pointer names."""
    size = path.stat().st_size
    path.write_bytes(pointer_text(size, newline).encode())
    return size


def message(path: Path, size: int) -> str:
    what = f"{path} is a Git LFS pointer ({size} bytes), not the file itself"
    return f"{what}: run `git lfs pull` where it was cloned"


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_pointer_is_recognised_by_its_first_bytes_and_names_the_real_size(tmp_path, newline):
    pointer = tmp_path / "scene.glb"
    pointer.write_bytes(pointer_text(12345, newline).encode())
    old = tmp_path / "old.ply"
    old.write_bytes(b"version https://hawser.github.com/spec/v1\noid sha256:00\nsize 77\n")
    text = tmp_path / "notes.txt"
    text.write_text("version 1 of my notes\nsize 3\n")  # starts like a pointer's key, is not one
    assert lfs_pointer_size(pointer) == 12345
    assert lfs_pointer_size(old) == 77
    assert lfs_pointer_size(text) is None
    assert lfs_pointer_size(tmp_path / "missing.glb") is None  # the reader reports a missing file
    with pytest.raises(LFSPointerError) as raised:
        reject_lfs_pointer(pointer)
    assert raised.value.describe() == message(pointer, 12345)


def test_a_large_file_starting_like_a_pointer_is_not_one(tmp_path):
    big = tmp_path / "big.json"
    big.write_bytes(pointer_text(5).encode() + b" " * 2000)  # over the specification's 1024 bytes
    assert lfs_pointer_size(big) is None


# ---------------------------------------------------------------- the importers


@pytest.fixture(scope="module")
def goat_inputs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("goat")
    write_two_room_scene(root / "scene_datasets" / "hm3d" / "val" / f"00800-{HASH}")
    write_goat_split(root / "goat_bench" / "hm3d" / "v1", "val_unseen", {HASH: goat_import_content()})
    return root


def import_goat(inputs: Path, out: Path):
    return run(
        "datasets", "import", "goat-hm3d", "--scenes", inputs / "scene_datasets",
        "--episodes", inputs / "goat_bench" / "hm3d" / "v1", out, "--size", "48x36",
    )  # fmt: skip


def copy_tree(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return target


@pytest.mark.parametrize(
    "relative, newline",
    [
        (f"scene_datasets/hm3d/val/00800-{HASH}/{HASH}.glb", "\n"),
        (f"scene_datasets/hm3d/val/00800-{HASH}/{HASH}.semantic.glb", "\r\n"),
        (f"goat_bench/hm3d/v1/val_unseen/content/{HASH}.json.gz", "\n"),
        (f"goat_bench/hm3d/v1/val_unseen/content/{HASH}.json.gz", "\r\n"),
    ],
)
def test_goat_import_names_a_pointer_in_place_of_a_mesh_or_episodes(goat_inputs, tmp_path, relative, newline):
    inputs = copy_tree(goat_inputs, tmp_path / "inputs")
    size = replace_by_pointer(inputs / relative, newline)
    out = tmp_path / "out"
    result = import_goat(inputs, out)
    assert_fails_cleanly(result, out, message(inputs / relative, size))


@pytest.fixture(scope="module")
def scannet_scans(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("scannet")
    python, sens = root / "python", root / "sens"
    write_scan(python)
    write_scan(sens, layout="sens", label_map=False)
    return {"python": python, "sens": sens}


@pytest.mark.parametrize(
    "layout, name, newline",
    [
        ("sens", f"{SCAN_ID}.sens", "\n"),
        ("sens", f"{SCAN_ID}.sens", "\r\n"),
        ("python", f"{SCAN_ID}_vh_clean_2.ply", "\n"),
        ("python", f"{SCAN_ID}.aggregation.json", "\r\n"),
        ("python", "color/3.jpg", "\n"),
    ],
)
def test_scannet_import_names_a_pointer_in_place_of_a_scan_file(
    scannet_scans, tmp_path, layout, name, newline
):
    scans = copy_tree(scannet_scans[layout], tmp_path / "scans")
    size = replace_by_pointer(scans / SCAN_ID / name, newline)
    out = tmp_path / "out"
    result = run("datasets", "import", "scannet", scans, out)
    assert_fails_cleanly(result, out, message(scans / SCAN_ID / name, size))


def test_label_map_pointer_is_named(scannet_scans, tmp_path):
    label_map = tmp_path / "scannetv2-labels.combined.tsv"
    size = 12
    label_map.write_bytes(pointer_text(size).encode())
    out = tmp_path / "out"
    result = run("datasets", "import", "scannet", scannet_scans["python"], out, "--label-map", label_map)
    assert_fails_cleanly(result, out, message(label_map, size))


def test_label_map_with_crlf_line_ends_reads_as_with_lf(scannet_scans, tmp_path):
    # The scans' label map is written with CRLF, as ScanNet releases it; the same rows with LF map alike.
    crlf = scannet_scans["python"] / "scannetv2-labels.combined.tsv"
    assert b"\r\n" in crlf.read_bytes()
    lf = tmp_path / "lf.tsv"
    lf.write_bytes(crlf.read_bytes().replace(b"\r\n", b"\n"))
    mapping = read_label_map(crlf)
    assert mapping == read_label_map(lf)
    assert mapping["kitchen cabinets"] == "kitchen cabinet"
    assert not any("\r" in key or "\r" in value for key, value in mapping.items())


def test_pointer_is_named_before_the_importer_loads_its_libraries(goat_inputs, tmp_path):
    # The check runs before the readers' imports (open3d, pygltflib): the command fails at its start.
    inputs = copy_tree(goat_inputs, tmp_path / "inputs")
    glb = inputs / f"scene_datasets/hm3d/val/00800-{HASH}/{HASH}.glb"
    size = replace_by_pointer(glb)
    script = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from msgnav_replay.cli import main\n"
        "result = CliRunner().invoke(main, sys.argv[1:])\n"
        "print(result.exit_code, 'open3d' in sys.modules, 'pygltflib' in sys.modules)\n"
        "print(result.output, end='')\n"
    )
    args = ["datasets", "import", "goat-hm3d", "--scenes", inputs / "scene_datasets",
            "--episodes", inputs / "goat_bench/hm3d/v1", tmp_path / "out"]  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True, check=True
    )
    status, output = done.stdout.split("\n", 1)
    assert status == "2 False False", done.stdout + done.stderr
    assert output.strip() == message(glb, size)


# ---------------------------------------------------------------- datasets and their validation


def test_validate_lists_every_pointer_of_a_dataset_folder(tmp_path):
    root = write_tiny_dataset(tmp_path / "tiny")
    frames = root / "scenes" / "tiny0" / "frames.parquet"
    image = sorted((root / "scenes" / "tiny0").rglob("*.png"))[0]
    sizes = {frames: replace_by_pointer(frames), image: replace_by_pointer(image, "\r\n")}
    result = run("datasets", "validate", root)
    assert result.exit_code == 2, result.output
    lines = result.output.splitlines()
    for path, size in sorted(sizes.items()):
        assert message(path, size) in lines
    assert f"{root}: 2 problem(s) found in" in lines[-1]


def test_dataset_reader_names_a_pointer_in_place_of_a_table(tmp_path):
    root = write_tiny_dataset(tmp_path / "tiny")
    episodes = root / "episodes.jsonl"
    size = replace_by_pointer(episodes)
    with pytest.raises(LFSPointerError) as raised:
        Dataset(root).episodes  # noqa: B018 - reading is the point
    assert raised.value.describe() == message(episodes, size)
