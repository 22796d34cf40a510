"""A tiny cluttered ScanNet scan (written by ``_scannet_scan.write_scan`` in ScanNet's real layout): a room
whose furniture leaves only a narrow free aisle, and a category with one instance no one reaches.

The room, in the y-up world (metres), floor y = 0 over x in [0, 4], z in [0, 3], walls as in
``_scannet_scan``:

- the aisle z in [1.2, 1.8] runs across the room; with the agent's 0.18 m radius its free floor is the strip
  z in [1.38, 1.62]. The recording walks along it and back, looking to either side;
- in front of it (z < 1.2), against the front wall: a shelf x [0, 1.3] z [0, 0.9] h 1.0, a table
  x [1.4, 2.6] z [0, 1.2] h 0.75 (centre (2.0, 0.6): every point of VVD's rings r = 0.5 and 0.75 lies in the
  table, the wall or the furniture beside it; the ring r = 1.0 reaches the strip), kitchen cabinets
  x [2.7, 4.0] z [0, 0.9] h 0.9;
- behind it (z > 1.8): chair A x [0.3, 0.7] z [1.9, 2.3] h 0.9 beside the aisle; a couch x [0.9, 2.6]
  z [2.1, 3.0] h 0.8; a bookshelf x [2.8, 3.2] z [1.8, 3.0] h 1.8 and a dresser x [3.2, 4.0] z [1.8, 2.2]
  h 1.2 closing off the corner x [3.2, 4.0] z [2.2, 3.0], where chair B x [3.7, 3.95] z [2.7, 2.95] h 0.9
  stands: the corner's free floor joins the aisle nowhere, and the aisle is more than 1 m from chair B
  (goal viewpoints lie within 1 m), so chair B has no reachable goal viewpoint.
- objectId k gives instance id k + 1: wall 0, floor 1, shelf 2, table 3, kitchen cabinets 4, chair A 5,
  couch 6, bookshelf 7, dresser 8, chair B 9.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _scannet_scan import CAMERA_HEIGHT, OBJECTS, write_scan

from msgnav_replay.dataset.build import look_pose

WALL, FLOOR = OBJECTS[0], OBJECTS[1]
CLUTTERED_OBJECTS = (
    WALL,
    FLOOR,
    ("shelf", 2, (((0.0, 0.0, 0.0), (1.3, 1.0, 0.9)),), (150, 120, 90)),
    ("table", 3, (((1.4, 0.0, 0.0), (2.6, 0.75, 1.2)),), (120, 70, 30)),
    ("kitchen cabinets", 4, (((2.7, 0.0, 0.0), (4.0, 0.9, 0.9)),), (230, 230, 240)),
    ("chair", 5, (((0.3, 0.0, 1.9), (0.7, 0.9, 2.3)),), (30, 60, 200)),
    ("couch", 6, (((0.9, 0.0, 2.1), (2.6, 0.8, 3.0)),), (170, 40, 40)),
    ("bookshelf", 7, (((2.8, 0.0, 1.8), (3.2, 1.8, 3.0)),), (90, 60, 160)),
    ("dresser", 8, (((3.2, 0.0, 1.8), (4.0, 1.2, 2.2)),), (200, 170, 60)),
    ("chair", 9, (((3.7, 0.0, 2.7), (3.95, 0.9, 2.95)),), (30, 60, 200)),
)
REACHABLE_CHAIR, UNREACHABLE_CHAIR = 6, 10
"""Instance ids (objectId + 1) of the two chairs."""
TABLE = 4
AISLE_Z = 1.5
FRAMES_PER_LEG = 16


def cluttered_trajectory() -> list[np.ndarray]:
    """Camera-to-world poses (y-up, OpenCV) along the aisle's middle, x 0.4 -> 3.6 and back, the camera
    turning between the front (yaw 180, -z) and the back (yaw 0, +z) of the room, 20 degrees down."""
    poses = []
    for leg, (start, end) in enumerate(((0.4, 3.6), (3.6, 0.4))):
        for k, x in enumerate(np.linspace(start, end, FRAMES_PER_LEG)):
            yaw = (180.0 if (k + leg) % 2 == 0 else 0.0) + (-35.0 if k % 4 < 2 else 35.0)
            poses.append(look_pose(np.array([x, CAMERA_HEIGHT, AISLE_Z]), yaw, -20.0))
    return poses


def write_cluttered_scan(root: Path) -> Path:
    """The cluttered scan (python export, instance-filt, label map) under ``root``; its folder."""
    return write_scan(root, objects=CLUTTERED_OBJECTS, unannotated=None, poses=cluttered_trajectory())
