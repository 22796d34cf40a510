"""A scene's frames: views rendered at its stations, or recorded frames converted, written as they come.

Rendered views: ``views_per_station`` views ``view_step_deg`` apart in yaw, centred on +z (or on the
station's heading, for a station placed at an episode's start), at
``camera_height`` above each station and pitched ``pitch_deg``, ``hfov_deg`` wide (MSGNav's agent).
Recorded frames: the source's images at the output size; instance images the source lacks are rendered
from the mesh with the frame's camera. Either way every frame's instance pixels are counted: a station
sees an instance well when one of its frames shows it on at least ``station_sight_fraction`` of its
pixels, and the frame showing each instance best is kept for cropped image goals. Images are encoded and
written on threads of their own (:class:`ImageWriter`; OpenCV's encoders release the GIL), so that the
next views render meanwhile.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import _schema as schema
from ._config import BuildConfig
from ._goals import BestViews
from ._mesh import SceneMesh
from ._render import Camera, intrinsics_from_hfov, look_pose, render, render_instances
from ._source import Recording
from ._stations import StationGraph
from ._writer import write_jpeg, write_png

FrameProgress = Callable[[int, int], None]
"""Told (frames written, frames in all) as a scene's views are written."""


def view_yaws(config: BuildConfig) -> np.ndarray:
    """Yaws (degrees) of a station's views, ``view_step_deg`` apart and centred on 0 (+z)."""
    return (np.arange(config.views_per_station) - (config.views_per_station - 1) / 2.0) * config.view_step_deg


@dataclass
class FrameLog:
    """What writing a scene's frames produced."""

    rows: list[dict] = field(default_factory=list)
    """frames.parquet rows in frame order."""
    station_counts: dict[int, np.ndarray] = field(default_factory=dict)
    """Per station, the most pixels any of its frames shows of each instance id."""
    best_views: BestViews = field(default_factory=BestViews.empty)
    rendered_instances: int = 0
    """Recorded frames whose instance image was rendered from the mesh."""

    def seen_from(self, min_pixels: float) -> dict[int, set[int]]:
        """instance id -> the stations that see it on at least ``min_pixels`` pixels of one view."""
        seen: dict[int, set[int]] = {}
        for station_id, counts in self.station_counts.items():
            for instance_id in np.flatnonzero(counts[1:] >= min_pixels) + 1:
                seen.setdefault(int(instance_id), set()).add(station_id)
        return seen


def frame_paths(frame_id: int) -> dict[str, str]:
    """Image paths of a frame relative to the scene folder: rgb/NNNNNN.jpg, depth/ and instances/ .png."""
    return {
        kind: f"{kind}/{frame_id:06d}.{ext}"
        for kind, ext in ((schema.RGB_DIR, "jpg"), (schema.DEPTH_DIR, "png"), (schema.INSTANCES_DIR, "png"))
    }


class ImageWriter:
    """Writes images on ``threads`` threads while the caller goes on; at most ``limit`` wait (their arrays
    are held until written). :meth:`finish` waits for all and raises the first error of any."""

    def __init__(self, threads: int = 2, limit: int = 24):
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="image-writer")
        self.limit = limit
        self.pending: deque[Future] = deque()

    def submit(self, write: Callable[..., None], *args) -> None:
        while len(self.pending) >= self.limit:
            self.pending.popleft().result()
        self.pending.append(self.pool.submit(write, *args))

    def finish(self) -> None:
        try:
            while self.pending:
                self.pending.popleft().result()
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _write_frame(
    writer: ImageWriter,
    scene_dir: Path,
    log: FrameLog,
    station_id: int,
    camera: Camera,
    frame_id: int,
    images: tuple[np.ndarray, np.ndarray, np.ndarray],
    depth_scale: float,
    config: BuildConfig,
    instance_count: int,
) -> None:
    rgb, depth, instances = images
    names = frame_paths(frame_id)
    writer.submit(write_jpeg, scene_dir / names[schema.RGB_DIR], rgb, config.jpeg_quality)
    writer.submit(write_png, scene_dir / names[schema.DEPTH_DIR], depth)
    writer.submit(write_png, scene_dir / names[schema.INSTANCES_DIR], instances)
    counts = np.bincount(instances.ravel(), minlength=instance_count + 1)
    previous = log.station_counts.get(station_id)
    log.station_counts[station_id] = counts if previous is None else np.maximum(previous, counts)
    log.best_views.add(frame_id, counts)
    log.rows.append(
        {
            "frame_id": frame_id,
            "station_id": station_id,
            "rgb": names[schema.RGB_DIR],
            "depth": names[schema.DEPTH_DIR],
            "instances": names[schema.INSTANCES_DIR],
            "pose": [float(v) for v in camera.pose.ravel()],
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
            "width": camera.width,
            "height": camera.height,
            "depth_scale": depth_scale,
        }
    )


def _make_folders(scene_dir: Path) -> None:
    for folder in (schema.RGB_DIR, schema.DEPTH_DIR, schema.INSTANCES_DIR):
        (scene_dir / folder).mkdir(parents=True, exist_ok=True)


def write_rendered_views(
    scene_dir: Path,
    mesh: SceneMesh,
    stations: StationGraph,
    config: BuildConfig,
    instance_count: int,
    progress: FrameProgress | None = None,
) -> FrameLog:
    """Render and write every station's views (frame id = station id * views per station + view),
    telling ``progress`` (frames written, frames in all) after each station."""
    fx, fy, cx, cy = intrinsics_from_hfov(config.width, config.height, config.hfov_deg)
    _make_folders(scene_dir)
    log, writer = FrameLog(), ImageWriter()
    try:
        for station_id, position in enumerate(stations.positions):
            eye = position + np.array([0.0, config.camera_height, 0.0])
            yaws = view_yaws(config)
            if stations.headings is not None:
                yaws = yaws + stations.headings[station_id]
            for view, yaw in enumerate(yaws):
                pose = look_pose(eye, float(yaw), config.pitch_deg)
                camera = Camera(pose, fx, fy, cx, cy, config.width, config.height)
                image = render(mesh, camera, config.max_depth)
                frame_id = station_id * config.views_per_station + view
                images = (image.rgb, image.depth_mm, image.instances)
                frame = (station_id, camera, frame_id, images, 1000.0)
                _write_frame(writer, scene_dir, log, *frame, config, instance_count)
            if progress is not None:
                progress(len(log.rows), len(stations.positions) * config.views_per_station)
    finally:
        writer.finish()
    return log


def write_recorded_frames(
    scene_dir: Path,
    mesh: SceneMesh,
    recording: Recording,
    frame_station: np.ndarray,
    config: BuildConfig,
    instance_count: int,
) -> FrameLog:
    """Convert and write every recorded frame, at its station; instance images rendered where missing."""
    _make_folders(scene_dir)
    log, writer = FrameLog(), ImageWriter()
    try:
        for frame, station_id in zip(recording.frames, frame_station, strict=True):
            camera = Camera(
                frame.pose, frame.fx, frame.fy, frame.cx, frame.cy, recording.width, recording.height
            )
            images = recording.load(frame)
            instances = images.instances
            if instances is None:
                instances = render_instances(mesh, camera)
                log.rendered_instances += 1
            _write_frame(
                writer,
                scene_dir,
                log,
                int(station_id),
                camera,
                frame.frame_id,
                (images.rgb, images.depth, instances),
                recording.depth_scale,
                config,
                instance_count,
            )
    finally:
        writer.finish()
    return log
