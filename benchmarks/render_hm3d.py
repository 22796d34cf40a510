"""Render speed of the HM3D renderer at 640x480 on a synthetic mesh of HM3D's scale.

Builds in memory a textured apartment as dense as a scanned HM3D mesh (every floor, ceiling, wall and box
a jittered grid of 5 cm cells: about 630k triangles, eight 2048x2048 textures) and its semantic twin (the
same surfaces with the triangles in reverse order, instance colours painted in a palette texture), moves
the instance ids onto the render mesh (closest points, as for an HM3D scene whose meshes differ), then
renders RGB, z-depth and instance images at 640x480 with the pipeline's renderer (``build.render``) as an
MSGNav station takes them (7 views 40 degrees apart, pitch -30, camera 1.31 m above the floor), in turn
with the literal reference kept here (one ray cast of the whole view, the exact numpy texture lookup
``shade_rgb``), which must give the same depth and instance images and the same RGB within
RGB_TOLERANCE. Times each in wall-clock and CPU seconds (all threads: the time on one core), and splits a
frame's CPU time into the ray cast of the view, the texture lookup of its hits and the writing of its
images, and times the same rays cast against a single triangle (open3d's cost per ray); compares one ray
cast of a station's 7 views with 7 casts; then renders and writes the stations' views (JPEG and two PNGs
each) as the pipeline does, in turn with the writing on the render thread and on ``ImageWriter``'s threads
while the next views render; and ends with one RESULT line. It uses only what the code before the faster
lookup had too, so that an older checkout's interpreter runs it against its own renderer.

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


def reference_render(
    mesh: SceneMesh, render_mesh: TexturedMesh, camera: Camera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The literal reference the renderer must match: one ray cast of the whole view on the calling thread,
    the exact numpy texture lookup (``shade_rgb``), the depth in millimetres rounded as the renderer's
    (z-depth t: floor(1000 t + 0.5), 0 for a miss or at ``MAX_DEPTH`` and beyond) and the hit triangle's
    instance id (0 for a miss); uint8 RGB [H*W, 3], uint16 depth and instance ids [H*W], row-major."""
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(camera)))
    triangle, distance = hits["primitive_ids"].numpy(), hits["t_hit"].numpy()
    rgb = shade_rgb(render_mesh, triangle, hits["primitive_uvs"].numpy())
    hit = np.isfinite(distance)
    near = hit & (distance < MAX_DEPTH)
    depth_mm = np.where(near, distance * np.float32(1000.0) + np.float32(0.5), np.float32(0.0))
    instances = np.where(hit, mesh.instance[np.where(hit, triangle, 0)], np.uint16(0))
    return rgb, depth_mm.astype(np.uint16), instances


RGB_TOLERANCE = (5, 1.0)
"""(largest, mean) RGB difference from the reference allowed, in levels: the bilinear weights in 1/32 texel
steps place a sample within 1/64 texel of the exact position, which moves a colour by at most 255 / 64
(about 4) levels between two neighbouring texels, plus one of rounding."""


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


class Clock:
    """Wall-clock and CPU seconds (all of the process's threads: the time on one core) of timed blocks."""

    def __init__(self) -> None:
        self.wall, self.cpu = 0.0, 0.0

    def __enter__(self) -> Clock:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall += time.perf_counter() - self._wall
        self.cpu += time.process_time() - self._cpu


def write_view(submit, folder: Path, index: int, view) -> None:
    """The view's images as the pipeline writes them, each handed to ``submit(write, *args)``."""
    submit(write_jpeg, folder / f"{index}.jpg", view.rgb, 88)
    submit(write_png, folder / f"{index}-depth.png", view.depth_mm)
    submit(write_png, folder / f"{index}-instances.png", view.instances)


def write_station_views(mesh: SceneMesh, cameras: list[Camera]) -> tuple[Clock, Clock, Clock]:
    """Clocks of rendering and writing every view, station by station, in turn: the writing on the render
    thread, then by ImageWriter (encoders on threads of their own) while the next views render; and of the
    writing alone (within the first)."""
    serial, overlapped, writing = Clock(), Clock(), Clock()
    with tempfile.TemporaryDirectory(prefix="render_hm3d_") as name:
        folder = Path(name)
        for station in range(0, len(cameras), 7):
            views = cameras[station : station + 7]
            with serial:
                for index, camera in enumerate(views):
                    view = render(mesh, camera, MAX_DEPTH)
                    with writing:
                        write_view(lambda write, *args: write(*args), folder, index, view)
            with overlapped:
                writer = ImageWriter()
                for index, camera in enumerate(views):
                    write_view(writer.submit, folder, index, render(mesh, camera, MAX_DEPTH))
                writer.finish()
    return serial, overlapped, writing


def batched_cast_ratio(mesh: SceneMesh, cameras: list[Camera]) -> float:
    """CPU time of one ray cast of all of a station's views over that of a cast per view (same rays)."""
    one, each = Clock(), Clock()
    for station in range(0, len(cameras), 7):
        rays = [camera_rays(camera) for camera in cameras[station : station + 7]]
        with one:
            mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(np.concatenate(rays)))
        with each:
            for view_rays in rays:
                mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(view_rays))
    return one.cpu / each.cpu


def one_triangle_cast_cpu(cameras: list[Camera]) -> float:
    """CPU seconds of casting the views' rays against one triangle, a floor under every camera that most
    of them hit: what open3d's ray cast costs before any mesh."""
    scene = o3d.t.geometry.RaycastingScene()
    floor = np.array([[-1000.0, 0.0, -1000.0], [1000.0, 0.0, -1000.0], [0.0, 0.0, 1000.0]], dtype=np.float32)
    scene.add_triangles(o3d.core.Tensor(floor), o3d.core.Tensor(np.array([[0, 1, 2]], dtype=np.uint32)))
    scene.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(cameras[0])))  # builds its BVH
    clock = Clock()
    for camera in cameras:
        rays = o3d.core.Tensor.from_numpy(camera_rays(camera))
        with clock:
            scene.cast_rays(rays)
    return clock.cpu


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
    reference_render(mesh, render_mesh, cameras[0])

    # Per camera, in turn: the renderer, the reference, and the renderer's parts (one ray cast of the view,
    # the fast and the exact shading of its hits), so that a burst of load on the machine hits all alike.
    rendering, reference, cast, shading, exact = Clock(), Clock(), Clock(), Clock(), Clock()
    hit_pixels, same_depth, same_instances, rgb_max, rgb_sum = 0, True, True, 0, 0
    for camera in cameras:
        with rendering:
            view = render(mesh, camera, MAX_DEPTH)
        with reference:
            reference_rgb, reference_depth, reference_instances = reference_render(mesh, render_mesh, camera)
        hit_pixels += int((view.depth_mm > 0).sum())
        same_depth &= bool(np.array_equal(view.depth_mm.ravel(), reference_depth))
        same_instances &= bool(np.array_equal(view.instances.ravel(), reference_instances))
        difference = np.abs(view.rgb.reshape(-1, 3).astype(np.int16) - reference_rgb)
        rgb_max, rgb_sum = max(rgb_max, int(difference.max())), rgb_sum + int(difference.sum())
        with cast:
            found = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(camera)))
        primitive = np.minimum(found["primitive_ids"].numpy(), triangles).astype(np.intp)
        barycentric = found["primitive_uvs"].numpy()
        with shading:
            mesh.shading.shade(SimpleNamespace(triangle=primitive, barycentric=barycentric))
        with exact:
            shade_rgb(render_mesh, primitive, barycentric)
    frames = len(cameras)
    rgb_mean = rgb_sum / (frames * WIDTH * HEIGHT * 3)
    assert same_depth, "depth images differ from the reference's"
    assert same_instances, "instance images differ from the reference's"
    assert rgb_max <= RGB_TOLERANCE[0] and rgb_mean < RGB_TOLERANCE[1], (
        f"RGB differs from the reference's by up to {rgb_max} levels, {rgb_mean:.3f} on average"
    )
    batched = batched_cast_ratio(mesh, cameras)
    one_triangle_s = one_triangle_cast_cpu(cameras)
    serial, overlapped, writing = write_station_views(mesh, cameras)

    def per_frame_ms(seconds: float) -> float:
        return 1000.0 * seconds / frames

    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"mesh: {triangles} triangles, {TEXTURES} textures of {TEXTURE_SIZE}^2, built in {build_s:.1f} s")
    print(
        f"instance ids onto the render mesh (closest points): {transfer_s:.1f} s, "
        f"{transfer_agreement:.4f} of the triangles with their own surface's id"
    )
    hit_share = hit_pixels / (frames * WIDTH * HEIGHT)
    print(
        f"{frames} frames of {WIDTH}x{HEIGHT}: {per_frame_ms(rendering.wall):.1f} ms each "
        f"({per_frame_ms(rendering.cpu):.1f} ms of CPU), {hit_share:.3f} of pixels hit"
    )
    print(
        f"reference (one ray cast, exact numpy lookup): {per_frame_ms(reference.wall):.1f} ms each "
        f"({per_frame_ms(reference.cpu):.1f} ms of CPU; {reference.wall / rendering.wall:.2f}x the "
        f"renderer's time); same depth and instance images, RGB within {rgb_max} levels "
        f"({rgb_mean:.4f} on average)"
    )
    print(
        f"CPU per frame: ray cast {per_frame_ms(cast.cpu):.1f} ms, texture lookup "
        f"{per_frame_ms(shading.cpu):.1f} ms (exact numpy lookup {per_frame_ms(exact.cpu):.1f} ms, "
        f"{exact.cpu / shading.cpu:.1f}x), writing the images {per_frame_ms(writing.cpu):.1f} ms; "
        f"the same rays cast against one triangle {per_frame_ms(one_triangle_s):.1f} ms; one ray cast of a "
        f"station's 7 views takes {batched:.2f}x the CPU of 7 casts"
    )
    print(
        f"views rendered and written (JPEG, two PNGs): {frames / serial.wall:.2f} frames/s with the writing "
        f"on the render thread, {frames / overlapped.wall:.2f} with ImageWriter's threads "
        f"({serial.wall / overlapped.wall:.2f}x); {frames / overlapped.cpu:.2f} frames per CPU second"
    )
    print(
        f"RESULT render_fps_640={frames / rendering.wall:.2f} baseline_fps_640={frames / reference.wall:.2f} "
        f"speedup={reference.wall / rendering.wall:.2f} triangles={triangles} "
        f"ms_per_frame={per_frame_ms(rendering.wall):.1f} written_fps_640={frames / overlapped.wall:.2f} "
        f"written_serial_fps_640={frames / serial.wall:.2f} peak_rss_mb={peak_rss_mb:.0f} "
        f"render_fps_640_one_core={frames / rendering.cpu:.2f} "
        f"baseline_fps_640_one_core={frames / reference.cpu:.2f} "
        f"written_fps_640_one_core={frames / overlapped.cpu:.2f} "
        f"cast_cpu_ms={per_frame_ms(cast.cpu):.1f} lookup_cpu_ms={per_frame_ms(shading.cpu):.1f} "
        f"writing_cpu_ms={per_frame_ms(writing.cpu):.1f} one_triangle_cast_cpu_ms="
        f"{per_frame_ms(one_triangle_s):.1f} batched_cast_cpu_ratio={batched:.2f} "
        f"rgb_max_diff={rgb_max} rgb_mean_diff={rgb_mean:.4f}"
    )


if __name__ == "__main__":
    main()
