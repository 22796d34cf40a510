"""Render speed of the HM3D renderer at 640x480 on a synthetic mesh of HM3D's scale.

Builds in memory a textured apartment as dense as a scanned HM3D mesh (every floor, ceiling, wall and box
a jittered grid of 5 cm cells: about 630k triangles, eight 2048x2048 textures) and its semantic twin (the
same surfaces with the triangles in reverse order, instance colours painted in a palette texture), moves
the instance ids onto the render mesh (closest points, as for an HM3D scene whose meshes differ), then
renders RGB, z-depth and instance images at 640x480 with the pipeline's renderer (``build.render``: bands of
rows on threads, ``TextureShading``'s texture lookup) as an MSGNav station takes them (7 views 40 degrees
apart, pitch -30, camera 1.31 m above the floor), in turn with the previous renderer kept here as the
baseline (one ray cast of the whole view, the exact numpy texture lookup ``shade_rgb``), which must give the
same instance images. Prints the id transfer's time, the time of one ray cast of a view against the
renderer's, and the shading's speed-up over the exact lookup on the same hits; then renders and writes the
stations' views (JPEG and two PNGs each) as the pipeline does, in turn with the writing on the render
thread and on ``ImageWriter``'s threads while the next views render; and ends with one RESULT line.

    python benchmarks/render_hm3d.py [--stations 3] [--cell 0.05]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import open3d as o3d

from msgnav_replay.dataset.build import Camera, SceneMesh, intrinsics_from_hfov, look_pose, render
from msgnav_replay.dataset.build._frames import ImageWriter
from msgnav_replay.dataset.build._render import camera_rays
from msgnav_replay.dataset.build._writer import write_jpeg, write_png
from msgnav_replay.dataset.sources.hm3d import (
    HM3DScene,
    SemanticTable,
    TexturedMesh,
    render_triangle_ids,
    semantic_mesh,
    shade_rgb,
)
from msgnav_replay.dataset.sources.hm3d._gltf import PackedTextures
from msgnav_replay.dataset.sources.hm3d._semantic_table import SemanticInstance

WIDTH, HEIGHT, HFOV, MAX_DEPTH = 640, 480, 90.0, 10.0
TEXTURES, TEXTURE_SIZE = 8, 2048
ROOMS_X, ROOMS_Z, ROOM, WALL_HEIGHT = 3, 4, 4.0, 2.5
PALETTE = 64
"""The semantic palette texture is PALETTE x 1 texels; instance k is texel k."""


def grid_surface(
    origin: np.ndarray, u_axis: np.ndarray, v_axis: np.ndarray, cell: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rectangle origin + s u_axis + t v_axis (s, t in [0, 1]) cut into cells of about ``cell`` metres,
    two triangles each, vertices jittered by 5 % of a cell along the normal; UVs are (s, t)."""
    n_u = max(1, int(round(np.linalg.norm(u_axis) / cell)))
    n_v = max(1, int(round(np.linalg.norm(v_axis) / cell)))
    s, t = np.meshgrid(np.linspace(0.0, 1.0, n_u + 1), np.linspace(0.0, 1.0, n_v + 1))
    normal = np.cross(u_axis, v_axis)
    normal /= np.linalg.norm(normal)
    jitter = rng.normal(0.0, 0.05 * cell, s.size)[:, None] * normal
    vertices = origin + s.reshape(-1, 1) * u_axis + t.reshape(-1, 1) * v_axis + jitter
    index = np.arange((n_u + 1) * (n_v + 1)).reshape(n_v + 1, n_u + 1)
    a, b, c, d = (
        index[:-1, :-1].ravel(),
        index[:-1, 1:].ravel(),
        index[1:, 1:].ravel(),
        index[1:, :-1].ravel(),
    )
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, triangles, np.stack([s.ravel(), t.ravel()], 1)


DOOR = (1.5, 2.5)
"""With doorways, each interior wall of a room is open between these distances along it (m)."""


def wall_spans(rooms: int, inner: bool, doorways: bool) -> list[tuple[float, float]]:
    """Spans (from, to) of a wall along ``rooms`` rooms, in metres from its start: the whole wall, or, for
    an inner wall with doorways, the wall with DOOR left open in every room's stretch."""
    if not (inner and doorways):
        return [(0.0, rooms * ROOM)]
    return [(r * ROOM + a, r * ROOM + b) for r in range(rooms) for a, b in ((0.0, DOOR[0]), (DOOR[1], ROOM))]


def apartment_surfaces(
    rng: np.random.Generator, doorways: bool = False
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """(origin, u_axis, v_axis, instance id) of every surface: floor, ceiling, the room walls (a grid of
    rooms, with a doorway in every room's stretch of an inner wall when ``doorways``) and two boxes per
    room (instances 1..)."""
    width, depth = ROOMS_X * ROOM, ROOMS_Z * ROOM
    x, y, z = np.eye(3)
    surfaces = [
        (np.zeros(3), width * x, depth * z, 0),
        (WALL_HEIGHT * y, depth * z, width * x, 0),
    ]
    for i in range(ROOMS_X + 1):
        for start, end in wall_spans(ROOMS_Z, 0 < i < ROOMS_X, doorways):
            surfaces.append((i * ROOM * x + start * z, (end - start) * z, WALL_HEIGHT * y, 0))
    for k in range(ROOMS_Z + 1):
        for start, end in wall_spans(ROOMS_X, 0 < k < ROOMS_Z, doorways):
            surfaces.append((k * ROOM * z + start * x, WALL_HEIGHT * y, (end - start) * x, 0))
    instance = 1
    for i in range(ROOMS_X):
        for k in range(ROOMS_Z):
            for _ in range(2):
                size = rng.uniform([0.4, 0.4, 0.4], [1.2, 1.6, 1.0])
                corner = np.array([i * ROOM, 0.0, k * ROOM]) + rng.uniform(
                    [0.2, 0, 0.2], [ROOM - 1.4, 0, ROOM - 1.2]
                )
                sx, sy, sz = size[0] * x, size[1] * y, size[2] * z
                surfaces += [
                    (corner, sx, sy, instance),
                    (corner + sz, sy, sx, instance),
                    (corner, sy, sz, instance),
                    (corner + sx, sz, sy, instance),
                    (corner + sy, sz, sx, instance),
                ]
                instance += 1
    return surfaces


def build_meshes(
    cell: float, seed: int = 0, doorways: bool = False
) -> tuple[TexturedMesh, TexturedMesh, SemanticTable]:
    """The render mesh, its semantic twin and the semantic table."""
    rng = np.random.default_rng(seed)
    vertices, triangles, uvs, render_texture, instance_of_vertex = [], [], [], [], []
    offset = 0
    for k, (origin, u_axis, v_axis, instance) in enumerate(apartment_surfaces(rng, doorways)):
        surface_vertices, surface_triangles, surface_uvs = grid_surface(origin, u_axis, v_axis, cell, rng)
        vertices.append(surface_vertices)
        triangles.append(surface_triangles + offset)
        uvs.append(surface_uvs)
        render_texture.append(np.full(len(surface_triangles), k % TEXTURES, dtype=np.int32))
        instance_of_vertex.append(np.full(len(surface_vertices), instance))
        offset += len(surface_vertices)
    vertices = np.concatenate(vertices).astype(np.float32)
    triangles = np.concatenate(triangles).astype(np.uint32)
    uvs = np.concatenate(uvs).astype(np.float32)
    noise = rng.integers(0, 256, (TEXTURES * TEXTURE_SIZE * TEXTURE_SIZE, 3), dtype=np.uint8)
    render = TexturedMesh(
        vertices=vertices,
        triangles=triangles,
        uvs=uvs,
        vertex_colours=np.zeros((len(vertices), 3), dtype=np.uint8),
        triangle_texture=np.concatenate(render_texture),
        textures=PackedTextures(
            texels=noise,
            offsets=np.arange(TEXTURES, dtype=np.int64) * TEXTURE_SIZE**2,
            widths=np.full(TEXTURES, TEXTURE_SIZE, dtype=np.int64),
            heights=np.full(TEXTURES, TEXTURE_SIZE, dtype=np.int64),
        ),
    )
    # Semantic twin: every vertex's UV on its instance's palette texel centre, colour (k, 255 - k, 7 k).
    instance = np.concatenate(instance_of_vertex)
    palette = np.array([[k, 255 - k, (7 * k) % 256] for k in range(PALETTE)], dtype=np.uint8)
    semantic = TexturedMesh(
        vertices=vertices,
        triangles=triangles[::-1].copy(),
        uvs=np.stack([(instance + 0.5) / PALETTE, np.full(len(instance), 0.5)], 1).astype(np.float32),
        vertex_colours=np.zeros((len(vertices), 3), dtype=np.uint8),
        triangle_texture=np.zeros(len(triangles), dtype=np.int32),
        textures=PackedTextures(
            texels=palette,
            offsets=np.array([0]),
            widths=np.array([PALETTE]),
            heights=np.array([1]),
        ),
    )
    table = SemanticTable(
        path="<synthetic>",
        instances={
            k: SemanticInstance(k, tuple(int(c) for c in palette[k]), "box", 0)
            for k in range(1, int(instance.max()) + 1)
        },
    )
    return render, semantic, table


def baseline_render(
    mesh: SceneMesh, render_mesh: TexturedMesh, camera: Camera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The previous renderer, kept as the baseline: one ray cast of the whole view on the calling thread
    and the exact numpy texture lookup (``shade_rgb``); RGB, z-depth (m, 0 = no hit) and instance ids of
    the view's pixels, row-major."""
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(camera)))
    triangle, distance = hits["primitive_ids"].numpy(), hits["t_hit"].numpy()
    rgb = shade_rgb(render_mesh, triangle, hits["primitive_uvs"].numpy())
    hit = np.isfinite(distance)
    instances = np.where(hit, mesh.instance[np.where(hit, triangle, 0)], np.uint16(0))
    return rgb, np.where(hit, distance, np.float32(0.0)), instances


def station_cameras(stations: int) -> list[Camera]:
    """7 views 40 degrees apart, pitch -30, at 1.31 m, at the centres of the first ``stations`` rooms."""
    fx, fy, cx, cy = intrinsics_from_hfov(WIDTH, HEIGHT, HFOV)
    cameras = []
    for station in range(stations):
        i, k = station % ROOMS_X, (station // ROOMS_X) % ROOMS_Z
        eye = np.array([(i + 0.5) * ROOM, 1.31, (k + 0.5) * ROOM])
        for yaw in (np.arange(7) - 3) * 40.0:
            cameras.append(Camera(look_pose(eye, float(yaw), -30.0), fx, fy, cx, cy, WIDTH, HEIGHT))
    return cameras


def write_view(submit, folder: Path, index: int, view) -> None:
    """The view's images as the pipeline writes them, each handed to ``submit(write, *args)``."""
    submit(write_jpeg, folder / f"{index}.jpg", view.rgb, 88)
    submit(write_png, folder / f"{index}-depth.png", view.depth_mm)
    submit(write_png, folder / f"{index}-instances.png", view.instances)


def write_station_views(mesh: SceneMesh, cameras: list[Camera]) -> tuple[float, float]:
    """Seconds to render and write every view, station by station, in turn: the writing on the render
    thread, then by ImageWriter (encoders on threads of their own) while the next views render."""
    serial_s, overlapped_s = 0.0, 0.0
    with tempfile.TemporaryDirectory(prefix="render_hm3d_") as name:
        folder = Path(name)
        for station in range(0, len(cameras), 7):
            views = cameras[station : station + 7]
            start = time.perf_counter()
            for index, camera in enumerate(views):
                write_view(lambda write, *args: write(*args), folder, index, render(mesh, camera, MAX_DEPTH))
            serial_s += time.perf_counter() - start
            start = time.perf_counter()
            writer = ImageWriter()
            for index, camera in enumerate(views):
                write_view(writer.submit, folder, index, render(mesh, camera, MAX_DEPTH))
            writer.finish()
            overlapped_s += time.perf_counter() - start
    return serial_s, overlapped_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stations", type=int, default=3)
    parser.add_argument(
        "--cell", type=float, default=0.05, help="grid cell size (m); smaller = more triangles"
    )
    args = parser.parse_args()

    start = time.perf_counter()
    render_mesh, semantic, table = build_meshes(args.cell)
    build_s = time.perf_counter() - start
    start = time.perf_counter()
    triangle_ids = render_triangle_ids(render_mesh, semantic_mesh(semantic, table))
    transfer_s = time.perf_counter() - start
    # Both meshes hold the same surfaces, so every render triangle should get its own surface's instance.
    painted = semantic.uvs[render_mesh.triangles[:, 0], 0] * PALETTE - 0.5
    transfer_agreement = float(np.mean(triangle_ids == np.rint(painted).astype(np.uint16)))
    del semantic
    mesh = HM3DScene(render_mesh, triangle_ids, table).scene_mesh()
    triangles = len(render_mesh.triangles)
    cameras = station_cameras(args.stations)
    render(mesh, cameras[0], MAX_DEPTH)  # warm-up: pools, caches
    baseline_render(mesh, render_mesh, cameras[0])

    # Per camera, in turn: the renderer, the baseline, and the renderer's parts (one ray cast of the view,
    # the fast and the exact shading of its hits), so that a burst of load on the machine hits all alike.
    render_s, baseline_s, cast_s, shading_s, exact_s = 0.0, 0.0, 0.0, 0.0, 0.0
    hit_pixels, same_instances = 0, True
    for camera in cameras:
        start = time.perf_counter()
        view = render(mesh, camera, MAX_DEPTH)
        render_s += time.perf_counter() - start
        start = time.perf_counter()
        _, _, baseline_instances = baseline_render(mesh, render_mesh, camera)
        baseline_s += time.perf_counter() - start
        hit_pixels += int((view.depth_mm > 0).sum())
        same_instances &= bool(np.array_equal(view.instances.ravel(), baseline_instances))
        start = time.perf_counter()
        found = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(camera)))
        cast_s += time.perf_counter() - start
        primitive = np.minimum(found["primitive_ids"].numpy(), triangles).astype(np.intp)
        barycentric = found["primitive_uvs"].numpy()
        start = time.perf_counter()
        mesh.shading.shade(SimpleNamespace(triangle=primitive, barycentric=barycentric))
        shading_s += time.perf_counter() - start
        start = time.perf_counter()
        shade_rgb(render_mesh, primitive, barycentric)
        exact_s += time.perf_counter() - start
    assert same_instances, "instance images differ from the baseline's"
    serial_s, overlapped_s = write_station_views(mesh, cameras)

    frames = len(cameras)
    ms_per_frame = 1000.0 * render_s / frames
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"mesh: {triangles} triangles, {TEXTURES} textures of {TEXTURE_SIZE}^2, built in {build_s:.1f} s")
    print(
        f"instance ids onto the render mesh (closest points): {transfer_s:.1f} s, "
        f"{transfer_agreement:.4f} of the triangles with their own surface's id"
    )
    hit_share = hit_pixels / (frames * WIDTH * HEIGHT)
    print(f"{frames} frames of {WIDTH}x{HEIGHT}: {ms_per_frame:.1f} ms each, {hit_share:.3f} of pixels hit")
    print(
        f"baseline (one ray cast, exact numpy lookup): {1000.0 * baseline_s / frames:.1f} ms each "
        f"({baseline_s / render_s:.2f}x the renderer's time)"
    )
    print(f"one ray cast of a view against the renderer's frame time: {cast_s / render_s:.2f}")
    print(
        f"shading one frame: {1000.0 * shading_s / frames:.1f} ms, exact numpy lookup "
        f"{1000.0 * exact_s / frames:.1f} ms ({exact_s / shading_s:.1f}x)"
    )
    print(
        f"views rendered and written (JPEG, two PNGs): {frames / serial_s:.2f} frames/s with the writing "
        f"on the render thread, {frames / overlapped_s:.2f} with ImageWriter's threads "
        f"({serial_s / overlapped_s:.2f}x)"
    )
    print(
        f"RESULT render_fps_640={frames / render_s:.2f} baseline_fps_640={frames / baseline_s:.2f} "
        f"speedup={baseline_s / render_s:.2f} triangles={triangles} ms_per_frame={ms_per_frame:.1f} "
        f"written_fps_640={frames / overlapped_s:.2f} written_serial_fps_640={frames / serial_s:.2f} "
        f"peak_rss_mb={peak_rss_mb:.0f}"
    )


if __name__ == "__main__":
    main()
