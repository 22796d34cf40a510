"""Render speed of the synthetic generator's ray-casting renderer (RGB + depth + instances per view).

Times a 640x480 view of a generated apartment and the ray cast alone, in one run,
and reports the shading share as a ratio. Ends with one RESULT line.
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d

from msgnav_replay.dataset.synth._furniture import furnish
from msgnav_replay.dataset.synth._layout import generate_apartment
from msgnav_replay.dataset.synth._mesh import build_scene_mesh
from msgnav_replay.dataset.synth._render import Camera, camera_rays, intrinsics_from_hfov, look_pose, render


def _best_of(function, repeats: int) -> float:
    """Fastest of ``repeats`` timed calls (s): the least disturbed by other load on the machine."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    rng = np.random.default_rng([0, 0, 0])
    apartment = generate_apartment(rng)
    objects = furnish(apartment, rng)
    mesh = build_scene_mesh(list(apartment.surfaces) + [o.surface() for o in objects])
    room = apartment.room("living room").interior
    eye = np.array([room.centre[0], 1.5, room.centre[1]])
    fx, fy, cx, cy = intrinsics_from_hfov(640, 480, 120.0)
    camera = Camera(look_pose(eye, 30.0, -30.0), fx, fy, cx, cy, 640, 480)
    rays = o3d.core.Tensor(camera_rays(camera))
    render(mesh, camera, 10.0)
    view_s = _best_of(lambda: render(mesh, camera, 10.0), 20)
    cast_s = _best_of(lambda: mesh.raycasting.cast_rays(rays), 20)
    print(f"{len(mesh.triangles)} triangles: view {view_s * 1000:.1f} ms, ray cast {cast_s * 1000:.1f} ms")
    print(
        f"RESULT render_640x480_ms={view_s * 1000:.1f} raycast_ms={cast_s * 1000:.1f} "
        f"render_over_raycast={view_s / cast_s:.2f} triangles={len(mesh.triangles)}"
    )


if __name__ == "__main__":
    main()
