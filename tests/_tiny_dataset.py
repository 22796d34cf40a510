"""A minimal, valid format-v1 dataset, written by hand for fast unit tests.

The scene ``tiny0`` is a 3 m x 2 m room (world x in [-0.5, 2.5], z in [-0.5, 1.5], floor y = 0):

- 3 stations on the line z = 0 at x = 0, 1, 2 (ids 0, 1, 2), linked 0-1 and 1-2 (symmetric);
- 2 frames per station (frame id = 2 * station + view): view 0 looks along +z, view 1 along -z,
  camera 1.5 m above the station, 32x32 px, hfov 90 degrees (fx = fy = 16 / tan 45 deg = 16, cx = cy = 16);
  depth is the distance to the wall in front (z = 1.5 -> 1500 mm, z = -0.5 -> 500 mm; depth_scale 1000),
  instances hold a 5x5 patch of an object's id around its projected centre, where it is in front;
- objects: 1 chair at (0.5, 0.45, 1.25) and 2 table at (1.5, 0.4, 1.25), both in the strip z in [1.0, 1.5];
- navmap: 0.05 m cells, origin (-0.5, -0.5), 40 rows (z) x 60 columns (x), all navigable except
  the object strip z >= 1.0 (rows 30..39);
- episodes: ``tiny0-e0`` (object goal 'chair' then description goal for the table, routes 0-1 and 1-2)
  and ``tiny0-e1`` (image goal of the chair, route 2-1-0, goal image ``goals/tiny0-e1-0.png``).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from msgnav_replay.dataset import _schema as schema

SCENE_ID = "tiny0"
SIZE = 32
FOCAL = 16.0  # SIZE / 2 / tan(hfov / 2) with hfov = 90 degrees
CAMERA_HEIGHT = 1.5
STATION_X = (0.0, 1.0, 2.0)
NEIGHBORS = {0: [1], 1: [0, 2], 2: [1]}
OBJECTS = (
    {
        "instance_id": 1,
        "category": "chair",
        "room": "living room",
        "center": [0.5, 0.45, 1.25],
        "half_extent": [0.25, 0.45, 0.25],
        "description": "the chair next to the table",
    },
    {
        "instance_id": 2,
        "category": "table",
        "room": "living room",
        "center": [1.5, 0.4, 1.25],
        "half_extent": [0.4, 0.4, 0.25],
        "description": "the table next to the chair",
    },
)
NAVMAP_ORIGIN = (-0.5, -0.5)
NAVMAP_RESOLUTION = 0.05
NAVMAP_SHAPE = (40, 60)
BLOCKED_FROM_ROW = 30  # z >= -0.5 + 30 * 0.05 = 1.0
WALL_Z = {+1: 1.5, -1: -0.5}
GOAL_IMAGE = "goals/tiny0-e1-0.png"

EPISODES = (
    {
        "episode_id": "tiny0-e0",
        "scene": SCENE_ID,
        "start_station": 0,
        "subtasks": [
            {
                "goal": {"type": "object", "category": "chair"},
                "target_ids": [1],
                "viewpoints": [[0.5, 0.0, 0.75]],
                "route": [0, 1],
            },
            {
                "goal": {"type": "description", "category": "table", "text": "the table next to the chair"},
                "target_ids": [2],
                "viewpoints": [[1.5, 0.0, 0.75], [1.25, 0.0, 0.5]],
                "route": [1, 2],
            },
        ],
    },
    {
        "episode_id": "tiny0-e1",
        "scene": SCENE_ID,
        "start_station": 2,
        "subtasks": [
            {
                "goal": {"type": "image", "category": "chair", "image": GOAL_IMAGE},
                "target_ids": [1],
                "viewpoints": [[0.5, 0.0, 0.75]],
                "route": [2, 1, 0],
            },
        ],
    },
)


def camera_to_world(position: np.ndarray, forward_z: int) -> np.ndarray:
    """4x4 pose of a level camera looking along world ``forward_z`` * +z, OpenCV axes in a y-up world.

    Columns of R are the camera axes in world coordinates: z = forward, y = down = (0, -1, 0),
    x = y cross z (right-handed), so looking along +z the image's right is world -x."""
    forward = np.array([0.0, 0.0, float(forward_z)])
    down = np.array([0.0, -1.0, 0.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([np.cross(down, forward), down, forward], axis=1)
    pose[:3, 3] = position
    return pose


def _render(pose: np.ndarray, forward_z: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB (a colour gradient), depth in mm (wall in front; 1 mm per mm) and instance ids of one view."""
    rows, cols = np.mgrid[0:SIZE, 0:SIZE]
    rgb = np.stack([rows * 8, cols * 8, np.full_like(rows, 128 if forward_z > 0 else 32)], axis=-1).astype(
        np.uint8
    )
    wall_distance = abs(WALL_Z[forward_z] - pose[2, 3])
    depth = np.full((SIZE, SIZE), round(wall_distance * 1000), dtype=np.uint16)
    instances = np.zeros((SIZE, SIZE), dtype=np.uint16)
    world_to_camera = np.linalg.inv(pose)
    for item in OBJECTS:
        x, y, z = world_to_camera[:3, :3] @ item["center"] + world_to_camera[:3, 3]
        if z <= 0:
            continue
        u, v = round(FOCAL * x / z + SIZE / 2), round(FOCAL * y / z + SIZE / 2)
        patch = (slice(max(v - 2, 0), max(v + 3, 0)), slice(max(u - 2, 0), max(u + 3, 0)))
        instances[patch] = item["instance_id"]
        depth[patch] = round(z * 1000)
        rgb[patch] = (200, 40, 40) if item["category"] == "chair" else (120, 80, 40)
    return rgb, depth, instances


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), pixels):
        raise OSError(f"could not write {path}")


def _write_table(path: Path, rows: list[dict], table_schema: pa.Schema) -> None:
    pq.write_table(pa.Table.from_pylist(rows, schema=table_schema), path)


def write_tiny_dataset(root: Path) -> Path:
    """Write the tiny dataset into the folder ``root`` (created if needed) and return ``root``."""
    root = Path(root)
    scene = root / schema.SCENES_DIR / SCENE_ID
    scene.mkdir(parents=True, exist_ok=True)
    (root / schema.DATASET_JSON).write_text(
        json.dumps(
            {
                "format": schema.FORMAT_NAME,
                "version": schema.FORMAT_VERSION,
                "name": "tiny",
                "success_distance": 0.25,
                "scenes": [SCENE_ID],
                "camera_height": CAMERA_HEIGHT,
                "license": "CC0-1.0",
                "source": "hand-written",
            },
            indent=2,
        )
    )

    stations = [
        {"station_id": i, "position": [x, 0.0, 0.0], "neighbors": NEIGHBORS[i]}
        for i, x in enumerate(STATION_X)
    ]
    _write_table(scene / schema.STATIONS_PARQUET, stations, schema.STATIONS_SCHEMA)

    frames = []
    for station in stations:
        for view, forward_z in enumerate((+1, -1)):
            frame_id = 2 * station["station_id"] + view
            pose = camera_to_world(np.array(station["position"]) + (0.0, CAMERA_HEIGHT, 0.0), forward_z)
            rgb, depth, instances = _render(pose, forward_z)
            names = {kind: f"{kind}/{frame_id:06d}.png" for kind in ("rgb", "depth", "instances")}
            for kind, image in zip(names, (rgb, depth, instances), strict=True):
                _write_png(scene / names[kind], image)
            frames.append(
                {
                    "frame_id": frame_id,
                    "station_id": station["station_id"],
                    **names,
                    "pose": pose.ravel().tolist(),
                    "fx": FOCAL,
                    "fy": FOCAL,
                    "cx": SIZE / 2,
                    "cy": SIZE / 2,
                    "width": SIZE,
                    "height": SIZE,
                    "depth_scale": 1000.0,
                }
            )
    _write_table(scene / schema.FRAMES_PARQUET, frames, schema.FRAMES_SCHEMA)

    objects = [
        {
            "instance_id": o["instance_id"],
            "category": o["category"],
            "room": o["room"],
            "center": o["center"],
            "bbox_min": (np.subtract(o["center"], o["half_extent"])).tolist(),
            "bbox_max": (np.add(o["center"], o["half_extent"])).tolist(),
            "description": o["description"],
        }
        for o in OBJECTS
    ]
    _write_table(scene / schema.OBJECTS_PARQUET, objects, schema.OBJECTS_SCHEMA)

    navigable = np.ones(NAVMAP_SHAPE, dtype=bool)
    navigable[BLOCKED_FROM_ROW:] = False
    np.savez(
        scene / schema.NAVMAP_NPZ,
        navigable=navigable,
        origin=np.array(NAVMAP_ORIGIN),
        resolution=np.float64(NAVMAP_RESOLUTION),
        floor_y=np.float64(0.0),
    )

    goal_pose = camera_to_world(np.array([0.5, CAMERA_HEIGHT, 0.75]), +1)
    _write_png(root / GOAL_IMAGE, _render(goal_pose, +1)[0])
    (root / schema.EPISODES_JSONL).write_text("".join(json.dumps(e) + "\n" for e in EPISODES))
    return root
