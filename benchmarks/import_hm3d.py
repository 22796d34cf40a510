"""Converting HM3D-scale scenes with GOAT-Bench episodes: wall time, frames per second, peak memory, and the
speed-up of converting them in parallel.

Writes the render benchmark's apartment (``render_hm3d.build_meshes`` with doorways: 3 x 4 rooms of 4 m,
about 640k triangles, eight 2048x2048 textures) in HM3D's layout (``<hash>.glb`` with its textures,
``<hash>.semantic.glb`` with the palette, ``<hash>.semantic.txt``; the tests' glTF writer) and a GOAT-Bench
content file with one episode per room (object, description and image subtasks on its boxes, view points
laid out as OVON's), ``--scenes`` copies of it under other hashes, then runs ``msgnav-replay datasets
import goat-hm3d`` on them in a child process once per worker count of ``--workers`` (into a fresh folder
each) and reports each conversion's wall time, the frames it wrote per second and the child's peak resident
memory, the speed-up of the last worker count over the first (t_first / t_last), and how long the same
import run again takes (it keeps the converted scenes). ``--size``, ``--cell`` and ``--station-spacing``
make the scenes smaller for a busy machine (the issue's HM3D-sized run: 640x480, cell 0.05, spacing 1.0).

    python benchmarks/import_hm3d.py [--size 640x480] [--cell 0.05] [--scenes 1] [--workers 1]

Last line: RESULT convert_s=<f> frames=<n> frames_per_s=<f> peak_rss_mb=<f> triangles=<n> [speedup=<f>
resumed_s=<f>] (convert_s, frames_per_s of the first worker count)
"""

from __future__ import annotations

import argparse
import gzip
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from render_hm3d import ROOM, ROOMS_X, ROOMS_Z, TEXTURES, build_meshes
from scipy.spatial.transform import Rotation

from msgnav_replay.dataset import Dataset
from msgnav_replay.dataset.sources.hm3d import (
    TexturedMesh,
    instance_boxes,
    render_triangle_ids,
    semantic_mesh,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _hm3d_inputs import GlbWriter, ovon_view_points, world_to_file, yaw_quaternion  # noqa: E402

HASH = "BenchHM3D01"
CATEGORIES = ("cabinet", "chair", "table", "sofa", "bed", "plant")


def category(instance_id: int) -> str:
    """Box k is a CATEGORIES[k % 6]."""
    return CATEGORIES[instance_id % len(CATEGORIES)]


def write_glb(path: Path, mesh: TexturedMesh, palette: bool) -> None:
    """One primitive per texture (its triangles and their vertices), in HM3D's z-up file frame."""
    writer = GlbWriter()
    primitives = []
    for texture in range(len(mesh.textures.widths)):
        triangles = mesh.triangles[mesh.triangle_texture == texture]
        if len(triangles) == 0:
            continue
        used, local = np.unique(triangles, return_inverse=True)
        image = mesh.textures.image(texture)
        material = writer.material(writer.texture(image))
        primitive = {
            "positions": world_to_file(mesh.vertices[used]),
            "triangles": local.reshape(-1, 3),
            "uvs": mesh.uvs[used],
            "material": material,
        }
        if palette:  # habitat-sim requires COLOR_0 on a semantic mesh; the ids come from the texture here
            primitive["colours"] = np.zeros((len(used), 3))
        primitives.append(primitive)
    writer.node(mesh=writer.mesh(primitives))
    writer.write(path)


def camera_rotation(yaw_deg: float, pitch_deg: float) -> list[float]:
    """[x, y, z, w] of a Habitat camera turned by yaw about +y, then pitched about its x axis."""
    return Rotation.from_euler("YX", [yaw_deg, pitch_deg], degrees=True).as_quat().tolist()


def goat_content(boxes: dict, scene_id: str, scene_hash: str = HASH) -> dict:
    """Goals for every box and one episode per room: object (the box's category), description and image
    goals on the room's two boxes."""
    goals: dict[str, list] = {}
    for instance_id, box in boxes.items():
        name = category(instance_id)
        room_x, room_z = (np.floor(box.center[[0, 2]] / ROOM) * ROOM).tolist()
        room = (room_x, room_z, room_x + ROOM, room_z + ROOM)
        others = tuple((tuple(b.bbox_min), tuple(b.bbox_max)) for i, b in boxes.items() if i != instance_id)
        view_points = ovon_view_points(tuple(box.bbox_min), tuple(box.bbox_max), room, obstacles=others)
        near = view_points[len(view_points) // 2]["agent_state"]["position"] if view_points else box.center
        offset = box.center[[0, 2]] - np.asarray(near)[[0, 2]]
        yaw = float(np.degrees(np.arctan2(-offset[0], -offset[1])))
        goals.setdefault(f"{scene_hash}.basis.glb_{name}", []).append(
            {
                "object_category": name,
                "object_id": f"{name}_{instance_id}",
                "position": box.center.tolist(),
                "children_object_categories": [],
                "view_points": view_points,
                "lang_desc": f"the {name} in the room at x {room_x:.0f}, z {room_z:.0f}",
                "image_goals": [
                    {
                        "position": [near[0], 1.31, near[2]],
                        "rotation": camera_rotation(yaw, -30.0),
                        "hfov": 90.0,
                        "image_dimensions": [480, 640],
                    }
                ],
            }
        )
    episodes = []
    for room in range(ROOMS_X * ROOMS_Z):
        first, second = 2 * room + 1, 2 * room + 2
        centre = [(room // ROOMS_Z + 0.5) * ROOM, 0.0, (room % ROOMS_Z + 0.5) * ROOM]
        episodes.append(
            {
                "episode_id": str(room),
                "scene_id": scene_id,
                "start_position": centre,
                "start_rotation": yaw_quaternion(45.0 * room),
                "tasks": [
                    [category(first), "object", None],
                    [category(second), "description", f"{category(second)}_{second}"],
                    [category(first), "image", f"{category(first)}_{first}", 0],
                ],
                "goals": [],
            }
        )
    return {"episodes": episodes, "goals": goals}


def scene_hashes(count: int) -> list[str]:
    """HASH, then ``BenchHM3D02``, ``BenchHM3D03``, ... (11 characters, as HM3D's)."""
    return [HASH] + [f"{HASH[:-2]}{k:02d}" for k in range(2, count + 1)]


def write_inputs(root: Path, cell: float, scenes: int = 1) -> tuple[Path, Path, int]:
    """The scene and episode folders (``scenes`` copies of the scene, each under its own hash); and the
    render mesh's triangle count."""
    render, semantic, table = build_meshes(cell, doorways=True)
    first = root / "scene_datasets" / "hm3d" / "val" / f"00900-{HASH}"
    first.mkdir(parents=True)
    write_glb(first / f"{HASH}.glb", render, palette=False)
    write_glb(first / f"{HASH}.semantic.glb", semantic, palette=True)
    lines = ["HM3D Semantic Annotations"] + [
        f'{i},{r:02X}{g:02X}{b:02X},"{category(i)}",{i // 2}'
        for i, (r, g, b) in ((i, instance.colour) for i, instance in table.instances.items())
    ]
    ids = render_triangle_ids(render, semantic_mesh(semantic, table))
    boxes = instance_boxes(render.vertices, render.triangles, ids)
    content = root / "goat" / "val_unseen" / "content"
    content.mkdir(parents=True)
    for index, name in enumerate(scene_hashes(scenes)):
        folder = first.with_name(f"{900 + index:05d}-{name}")
        folder.mkdir(exist_ok=True)
        for suffix in (".glb", ".semantic.glb"):
            if name != HASH:
                shutil.copyfile(first / f"{HASH}{suffix}", folder / f"{name}{suffix}")
        (folder / f"{name}.semantic.txt").write_text("\n".join(lines) + "\n")
        with gzip.open(content / f"{name}.json.gz", "wt") as handle:
            json.dump(goat_content(boxes, f"hm3d/val/{folder.name}/{name}.basis.glb", name), handle)
    return root / "scene_datasets", root / "goat", len(render.triangles)


def convert(command: list[str]) -> tuple[float, str]:
    """Run an import; its wall time (s) and output."""
    start = time.perf_counter()
    completed = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if completed.returncode != 0:
        raise SystemExit(completed.stderr or completed.stdout)
    return seconds, completed.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x480")
    parser.add_argument(
        "--cell", type=float, default=0.05, help="grid cell size (m); smaller = more triangles"
    )
    parser.add_argument("--station-spacing", type=float, default=1.0, help="station grid spacing (m)")
    parser.add_argument("--scenes", type=int, default=1, help="copies of the scene to convert")
    parser.add_argument("--workers", default="1", help="comma-separated worker counts, each run afresh")
    args = parser.parse_args()
    worker_counts = [int(w) for w in args.workers.split(",")]
    with tempfile.TemporaryDirectory(prefix="import_hm3d_") as folder:
        start = time.perf_counter()
        scenes, episodes, triangles = write_inputs(Path(folder), args.cell, args.scenes)
        write_s = time.perf_counter() - start
        print(
            f"inputs: {args.scenes} x {triangles} triangles, {TEXTURES} textures, written in {write_s:.1f} s"
        )
        runs = {}
        for workers in worker_counts:
            out = Path(folder) / f"dataset-{workers}"
            command = [
                str(Path(sys.executable).with_name("msgnav-replay")),
                "datasets", "import", "goat-hm3d", "--scenes", str(scenes), "--episodes", str(episodes),
                str(out), "--size", args.size, "--station-spacing", str(args.station_spacing),
                "--workers", str(workers),
            ]  # fmt: skip
            seconds, output = convert(command)
            peaks = [line for line in output.splitlines() if line.strip().startswith("memory")]
            dataset = Dataset(out)
            frames = sum(len(dataset.scene(s).frames) for s in dataset.info.scenes)
            subtasks = sum(len(e.subtasks) for e in dataset.episodes)
            runs[workers] = (seconds, frames)
            print(
                f"{workers} worker(s): {seconds:.1f} s, {frames} frames at {args.size} "
                f"({frames / seconds:.2f} frames/s), {subtasks} subtasks; {' '.join(peaks).strip()}"
            )
        resumed_s, _ = convert(command)
        print(f"the last import run again (keeps its {args.scenes} scenes): {resumed_s:.1f} s")
        peak_rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    convert_s, frames = runs[worker_counts[0]]
    line = (
        f"RESULT convert_s={convert_s:.1f} frames={frames} frames_per_s={frames / convert_s:.2f} "
        f"peak_rss_mb={peak_rss_mb:.0f} triangles={triangles}"
    )
    if len(worker_counts) > 1:
        line += f" speedup={convert_s / runs[worker_counts[-1]][0]:.2f} resumed_s={resumed_s:.1f}"
    print(line)


if __name__ == "__main__":
    main()
