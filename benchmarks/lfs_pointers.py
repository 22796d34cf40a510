"""How long the importers take to name a Git LFS pointer standing in place of an input (target: under 2 s).

Writes, in a temporary folder, a pointer file (``version https://git-lfs...``, ``oid``, ``size``) in place of
an HM3D render mesh (``<hash>.glb``), GOAT-Bench episodes (``content/<hash>.json.gz``), a ScanNet ``.sens``
and a ScanNet mesh (``_vh_clean_2.ply``), and times ``datasets import`` on each in fresh processes (the
median of ``--repeats`` runs, wall and CPU time), beside ``msgnav-replay --version`` (what any answer
costs). Each must exit 2 with the pointer's message.

    python benchmarks/lfs_pointers.py [--repeats 3]

Last line: RESULT glb_s=<f> episodes_s=<f> sens_s=<f> ply_s=<f> version_s=<f>
"""

from __future__ import annotations

import argparse
import gzip
import json
import tempfile
from pathlib import Path

from cli_errors import median_seconds  # benchmarks/ is on the path of a script run from it

POINTER = (
    "version https://git-lfs.github.com/spec/v1\n"
    "oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\n"
    "size 52428800\n"
)
HASH = "TEEsavR23oF"
SCAN = "scene0000_00"


def cases(root: Path) -> dict[str, tuple[list[str], Path]]:
    """name -> (the command's arguments, the pointer file it must name)."""
    glb_inputs, goat_inputs = root / "glb", root / "episodes"
    for inputs in (glb_inputs, goat_inputs):
        scene = inputs / "scenes" / "hm3d" / "val" / f"00800-{HASH}"
        scene.mkdir(parents=True)
        (inputs / "goat" / "val_unseen" / "content").mkdir(parents=True)
    (glb_inputs / "scenes" / "hm3d" / "val" / f"00800-{HASH}" / f"{HASH}.glb").write_text(POINTER)
    with gzip.open(glb_inputs / "goat" / "val_unseen" / "content" / f"{HASH}.json.gz", "wt") as handle:
        json.dump({"episodes": [], "goals": {}}, handle)
    (goat_inputs / "goat" / "val_unseen" / "content" / f"{HASH}.json.gz").write_text(POINTER)
    sens_scans, ply_scans = root / "sens" / "scans", root / "ply" / "scans"
    for scans in (sens_scans, ply_scans):
        (scans / SCAN).mkdir(parents=True)
    (sens_scans / SCAN / f"{SCAN}_vh_clean_2.ply").write_bytes(b"ply\n")
    (sens_scans / SCAN / f"{SCAN}.sens").write_text(POINTER)
    (ply_scans / SCAN / f"{SCAN}_vh_clean_2.ply").write_text(POINTER)

    def goat(inputs: Path) -> list[str]:
        scenes, episodes = inputs / "scenes", inputs / "goat"
        return ["datasets", "import", "goat-hm3d", "--scenes", str(scenes), "--episodes", str(episodes),
                str(inputs / "out")]  # fmt: skip

    return {
        "glb": (goat(glb_inputs), glb_inputs / "scenes" / "hm3d" / "val" / f"00800-{HASH}" / f"{HASH}.glb"),
        "episodes": (goat(goat_inputs), goat_inputs / "goat" / "val_unseen" / "content" / f"{HASH}.json.gz"),
        "sens": (
            ["datasets", "import", "scannet", str(sens_scans), str(root / "out-sens")],
            sens_scans / SCAN / f"{SCAN}.sens",
        ),  # fmt: skip
        "ply": (
            ["datasets", "import", "scannet", str(ply_scans), str(root / "out-ply")],
            ply_scans / SCAN / f"{SCAN}_vh_clean_2.ply",
        ),  # fmt: skip
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    figures = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, (arguments, pointer) in cases(Path(folder)).items():
            wall, cpu = median_seconds(arguments, args.repeats, 2, f"{pointer} is a Git LFS pointer")
            print(f"{name:9s} {wall:.2f} s wall, {cpu:.2f} s CPU")
            figures[f"{name}_s"] = wall
    wall, cpu = median_seconds(["--version"], args.repeats, 0, "")
    print(f"--version {wall:.2f} s wall, {cpu:.2f} s CPU")
    figures["version_s"] = wall
    print("RESULT " + " ".join(f"{key}={value:.2f}" for key, value in figures.items()))


if __name__ == "__main__":
    main()
