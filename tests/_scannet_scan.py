"""Tiny ScanNet v2 scans written in ScanNet's real layout, for the importer's tests.

The room, in the format's y-up world (metres; the importer must recover these coordinates):

- floor y = 0 over x in [0, 4], z in [0, 3]; walls 0.1 m thick outside it, 2.5 m high; no ceiling
  (as in many scans);
- objects (label in aggregation.json -> what the label map makes of it):
  table x [1.5, 2.5] z [1.2, 1.8] h 0.75; chair x [1.8, 2.2] z [1.95, 2.35] h 0.9;
  'kitchen cabinets' (-> 'kitchen cabinet') x [3.4, 3.95] z [0.05, 1.0] h 0.9, centre
  (3.675, 0.45, 0.525); 'fish tank' (not in the label map) on the cabinet x [3.5, 3.9] z [0.35, 0.65]
  y [0.9, 1.2]; trash can x [0.1, 0.4] z [2.6, 2.9] h 0.5; an unnamed 'object' x [0.1, 0.3]
  z [0.1, 0.3] h 0.2; 'wall' (one object, four boxes) and 'floor'; an unannotated box x [1.0, 1.2]
  z [2.7, 2.9] h 0.3 whose segment is in no group;
- objectId k gives instance id k + 1: wall 0, floor 1, table 2, chair 3, kitchen cabinets 4, fish tank 5,
  trash can 6, object 7.

The scan stores it as ScanNet does: z up, in the raw frame of the sensor, with ``axisAlignment`` A the
raw -> aligned transform (a 30 degree turn about z and a shift), so raw = A^-1 (x, -z, y) of a y-up point
(x, y, z). The mesh is a binary little-endian PLY with alpha and ``vertex_indices`` faces; each box is one
segment with an arbitrary id. Frames: a loop of ``FRAMES`` camera positions 1.4 m above the floor looking
at the room's middle; colour JPEGs at 324x242 (ScanNet's 1296x968 / 4) and 16-bit millimetre depth PNGs
at 160x120 (640x480 / 4), each with ScanNet's intrinsics / 4, rendered from the mesh by the pipeline's
ray caster; poses printed '%f' as ScanNet does, frame ``LOST_FRAME`` all -inf (lost tracking). Optional:
``instance-filt/N.png`` at colour resolution (8-bit, objectId + 1), the label map TSV with its 17 columns
(CRLF line ends, as ScanNet ships it),
and, instead of the python export, the SensReader c++ layout (frame-000000.color.jpg, .depth.pgm with
swapped bytes, .pose.txt, _info.txt) or the downloaded ``sceneXXXX_YY.sens`` alone (``write_sens``, the same
JPEG bytes and depth values, float32 poses, ``IMU_FRAMES`` IMU frames after the frames).
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from msgnav_replay.dataset.build import SceneMesh, VertexColourShading, look_pose, render
from msgnav_replay.dataset.build._render import Camera

SCAN_ID = "scene0042_00"
FRAMES = 24
LOST_FRAME = 5
IMU_FRAMES = 3
CAMERA_HEIGHT = 1.4
COLOUR_SIZE = (324, 242)
DEPTH_SIZE = (160, 120)
COLOUR_K = (1170.187988 / 4, 1170.187988 / 4, (647.75 + 0.5) / 4 - 0.5, (483.75 + 0.5) / 4 - 0.5)
DEPTH_K = (577.870605 / 4, 577.870605 / 4, (319.5 + 0.5) / 4 - 0.5, (239.5 + 0.5) / 4 - 0.5)
SCENE_TYPE = "Kitchen"
CABINET_CENTRE = (3.675, 0.45, 0.525)
"""The kitchen cabinets' box centre in the y-up world."""

# (label, objectId, boxes in the y-up world as ((x0, y0, z0), (x1, y1, z1)), RGB)
OBJECTS = (
    (
        "wall",
        0,
        (
            ((-0.1, 0.0, -0.1), (4.1, 2.5, 0.0)),
            ((-0.1, 0.0, 3.0), (4.1, 2.5, 3.1)),
            ((-0.1, 0.0, 0.0), (0.0, 2.5, 3.0)),
            ((4.0, 0.0, 0.0), (4.1, 2.5, 3.0)),
        ),
        (200, 200, 190),
    ),
    ("floor", 1, (((0.0, -0.05, 0.0), (4.0, 0.0, 3.0)),), (150, 110, 70)),
    ("table", 2, (((1.5, 0.0, 1.2), (2.5, 0.75, 1.8)),), (120, 70, 30)),
    ("chair", 3, (((1.8, 0.0, 1.95), (2.2, 0.9, 2.35)),), (30, 60, 200)),
    ("kitchen cabinets", 4, (((3.4, 0.0, 0.05), (3.95, 0.9, 1.0)),), (230, 230, 240)),
    ("fish tank", 5, (((3.5, 0.9, 0.35), (3.9, 1.2, 0.65)),), (40, 200, 210)),
    ("trash can", 6, (((0.1, 0.0, 2.6), (0.4, 0.5, 2.9)),), (40, 160, 40)),
    ("object", 7, (((0.1, 0.0, 0.1), (0.3, 0.2, 0.3)),), (200, 40, 160)),
)
UNANNOTATED_BOX = ((1.0, 0.0, 2.7), (1.2, 0.3, 2.9))

LABEL_MAP_HEADER = (
    "id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\teigen13class\t"
    "ModelNet40\tModelNet10\tShapeNetCore55\tsynsetoffset\twnsynsetid\twnsynsetkey\tmpcat40\tmpcat40index"
)
LABEL_MAP_ROWS = (  # rows of the public scannetv2-labels.combined.tsv
    "1\twall\twall\t8277\t1\t12\twall\twall\tWall\t\t\t\t\tn04546855\twall.n.01\twall\t1",
    "2\tchair\tchair\t4646\t5\t4\tchair\tchair\tChair\tchair\tchair\tchair\t3001627\tn03001627\tchair.n.01\tchair\t3",
    "3\tfloor\tfloor\t1553\t2\t5\tfloor\tfloor\tFloor\t\t\t\t\tn03365592\tfloor.n.01\tfloor\t2",
    "4\ttable\ttable\t1170\t7\t10\ttable\ttable\tTable\ttable\ttable\ttable\t4379243\tn04379243\ttable.n.02\ttable\t5",
    "56\ttrash can\ttrash can\t1090\t39\t6\tgarbage bin\totherfurniture\tFurniture\t\t\ttrash_bin\t2747177\t"
    "n02747177\tashcan.n.01\tobjects\t39",
    "1163\tobject\tobject\t1313\t40\t7\t\totherprop\tObjects\t\t\t\t\t\t\tobjects\t39",
    "29\tkitchen cabinets\tkitchen cabinet\t289\t3\t6\tcabinet\tcabinet\tFurniture\t\t\tcabinet\t2933112\t"
    "n02933112\tcabinet.n.01\tcabinet\t7",
)

_ANGLE = np.radians(30.0)
ALIGNMENT = np.array(
    [
        [np.cos(_ANGLE), -np.sin(_ANGLE), 0.0, 1.5],
        [np.sin(_ANGLE), np.cos(_ANGLE), 0.0, -0.5],
        [0.0, 0.0, 1.0, 0.02],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""axisAlignment: raw scan -> aligned (z up)."""
_Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
"""(x, y, z) y-up -> (x, -z, y) z-up."""
WORLD_TO_RAW = np.linalg.inv(ALIGNMENT) @ _Y_UP_TO_Z_UP
"""A y-up world transform -> the scan's raw frame."""


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """8 corners and 12 triangles wound outward."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = lo + np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * (hi - lo)
    faces = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    a, b, c = (corners[faces[:, k]] for k in range(3))
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - (lo + hi) / 2) < 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return corners, faces


def room_mesh(objects=OBJECTS, unannotated=UNANNOTATED_BOX):
    """y-up vertices [V, 3], colours [V, 3] uint8, faces [F, 3], segment id [V], instance id per face, of
    the ``objects`` (OBJECTS' layout) and an ``unannotated`` box (none when None)."""
    vertices, colours, faces, segments, face_instance = [], [], [], [], []
    parts = [(label, oid, box, rgb) for label, oid, boxes, rgb in objects for box in boxes]
    if unannotated is not None:
        parts.append(("", None, unannotated, (90, 90, 90)))
    for k, (_, object_id, (lo, hi), rgb) in enumerate(parts):
        corners, box_faces = box_mesh(lo, hi)
        faces.append(box_faces + sum(len(v) for v in vertices))
        vertices.append(corners)
        colours.append(np.tile(rgb, (8, 1)))
        segments.append(np.full(8, 1000 + 13 * k))
        face_instance.append(np.full(12, 0 if object_id is None else object_id + 1))
    return (
        np.concatenate(vertices),
        np.concatenate(colours).astype(np.uint8),
        np.concatenate(faces),
        np.concatenate(segments),
        np.concatenate(face_instance),
    )


def _groups(segments_of_part: list[int], objects=OBJECTS) -> list[dict]:
    groups, k = [], 0
    for label, object_id, boxes, _ in objects:
        ids = segments_of_part[k : k + len(boxes)]
        k += len(boxes)
        groups.append({"id": object_id, "objectId": object_id, "segments": ids, "label": label})
    return groups


def write_ply(path: Path, vertices: np.ndarray, colours: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY as ScanNet's _vh_clean_2.ply: x y z float, red green blue alpha uchar."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment VCGLIB generated\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    vertex = np.zeros(len(vertices), dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
    vertex["xyz"], vertex["rgba"][:, :3], vertex["rgba"][:, 3] = vertices, colours, 255
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", 3)])
    face["n"], face["v"] = 3, faces
    path.write_bytes(header.encode() + vertex.tobytes() + face.tobytes())


def trajectory() -> list[np.ndarray]:
    """Camera-to-world poses (y-up, OpenCV) of a loop around the table, looking at the room's middle."""
    corners = np.array([[0.6, 0.6], [3.0, 0.6], [3.0, 2.55], [0.6, 2.55], [0.6, 1.0]])
    lengths = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    poses = []
    for s in np.linspace(0.0, lengths.sum(), FRAMES, endpoint=False):
        leg = min(int(np.searchsorted(np.cumsum(lengths), s, side="right")), len(lengths) - 1)
        t = (s - np.concatenate([[0.0], np.cumsum(lengths)])[leg]) / lengths[leg]
        x, z = corners[leg] + t * (corners[leg + 1] - corners[leg])
        yaw = np.degrees(np.arctan2(2.0 - x, 1.5 - z))
        poses.append(look_pose(np.array([x, CAMERA_HEIGHT, z]), float(yaw), -20.0))
    return poses


def _matrix_text(matrix: np.ndarray) -> str:
    """Four lines of '%f' numbers, as SensReader's save_mat_to_file writes them."""
    return "".join(" ".join(f"{v:f}" for v in row) + "\n" for row in matrix)


def _intrinsic_matrix(k: tuple[float, float, float, float]) -> np.ndarray:
    fx, fy, cx, cy = k
    return np.array([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def write_scan(
    root: Path,
    *,
    layout: str = "python",
    instance_filt: bool = True,
    alignment: bool = True,
    label_map: bool = True,
    inside_out: bool = False,
    objects=OBJECTS,
    unannotated=UNANNOTATED_BOX,
    poses: list[np.ndarray] | None = None,
) -> Path:
    """Write scan ``SCAN_ID`` under ``root`` (the folder ``root/SCAN_ID``); returns the scan folder.
    ``inside_out`` reverses the mesh's winding (its normals point into the objects); ``objects``,
    ``unannotated`` and ``poses`` (camera-to-world, y-up; default :func:`trajectory`) make another room."""
    scan = root / SCAN_ID
    scan.mkdir(parents=True)
    poses = trajectory() if poses is None else poses
    world_vertices, colours, faces, segments, face_instance = room_mesh(objects, unannotated)
    to_raw = WORLD_TO_RAW if alignment else _Y_UP_TO_Z_UP
    raw = world_vertices @ to_raw[:3, :3].T + to_raw[:3, 3]
    write_ply(scan / f"{SCAN_ID}_vh_clean_2.ply", raw, colours, faces[:, [0, 2, 1]] if inside_out else faces)
    part_segments = [int(s) for s in segments[::8]]
    (scan / f"{SCAN_ID}_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"params": {"kThresh": "0.0001", "segMinVerts": "20"}, "sceneId": SCAN_ID,
                    "segIndices": [int(s) for s in segments]})
    )  # fmt: skip
    (scan / f"{SCAN_ID}.aggregation.json").write_text(
        json.dumps({"sceneId": f"scannet.{SCAN_ID}", "appId": "Aggregator.v2",
                    "segGroups": _groups(part_segments, objects),
                    "segmentsFile": f"scannet.{SCAN_ID}_vh_clean_2.0.010000.segs.json"})
    )  # fmt: skip
    meta = {
        "colorHeight": COLOUR_SIZE[1],
        "colorWidth": COLOUR_SIZE[0],
        "depthHeight": DEPTH_SIZE[1],
        "depthWidth": DEPTH_SIZE[0],
        "fx_color": COLOUR_K[0],
        "fx_depth": DEPTH_K[0],
        "numColorFrames": len(poses),
        "numDepthFrames": len(poses),
        "sceneType": SCENE_TYPE,
    }
    if alignment:
        meta["axisAlignment"] = " ".join(f"{v:f}" for v in ALIGNMENT.ravel()) + " "
    (scan / f"{SCAN_ID}.txt").write_text("".join(f"{k} = {v}\n" for k, v in sorted(meta.items())))
    if label_map:
        (root / "scannetv2-labels.combined.tsv").write_bytes(  # CRLF line ends, as the released file
            ("\r\n".join((LABEL_MAP_HEADER, *LABEL_MAP_ROWS)) + "\r\n").encode()
        )

    mesh = SceneMesh.build(
        world_vertices, faces, face_instance, VertexColourShading(colours, faces.astype(np.uint32))
    )
    folder = {"python": scan, "cpp": scan / "frames", "sens": scan}[layout]
    for name in ("color", "depth", "pose", "intrinsic", "instance-filt") if layout == "python" else ("",):
        (folder / name).mkdir(parents=True, exist_ok=True)
    sens_frames = []
    for index, pose in enumerate(poses):
        colour = render(mesh, Camera(pose, *COLOUR_K, *COLOUR_SIZE), 20.0)
        depth = render(mesh, Camera(pose, *DEPTH_K, *DEPTH_SIZE), 20.0).depth_mm
        raw_pose = to_raw @ pose
        if index == LOST_FRAME:
            raw_pose = np.full((4, 4), -np.inf)
        bgr = cv2.cvtColor(colour.rgb, cv2.COLOR_RGB2BGR)
        jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
        if layout == "sens":
            sens_frames.append((jpeg, depth, raw_pose))
        elif layout == "python":
            (folder / "color" / f"{index}.jpg").write_bytes(jpeg)
            cv2.imwrite(str(folder / "depth" / f"{index}.png"), depth)
            (folder / "pose" / f"{index}.txt").write_text(_matrix_text(raw_pose))
            if instance_filt:
                filt = np.where(colour.instances < 256, colour.instances, 0).astype(np.uint8)
                cv2.imwrite(str(folder / "instance-filt" / f"{index}.png"), filt)
        else:
            stem = folder / f"frame-{index:06d}"
            Path(f"{stem}.color.jpg").write_bytes(jpeg)
            # A binary PGM with the bytes of each value swapped (big-endian), as saveAsPGM writes it.
            pgm = "P5\n# data values are 16-bit each; depth shift is 1000\n" + "{} {}\n65535\n".format(
                *DEPTH_SIZE
            )
            Path(f"{stem}.depth.pgm").write_bytes(pgm.encode() + depth.astype(">u2").tobytes())
            Path(f"{stem}.pose.txt").write_text(_matrix_text(raw_pose))
    if not instance_filt and layout == "python":
        (folder / "instance-filt").rmdir()
    if layout == "sens":
        write_sens(scan / f"{SCAN_ID}.sens", sens_frames)
    elif layout == "python":
        (folder / "intrinsic" / "intrinsic_color.txt").write_text(_matrix_text(_intrinsic_matrix(COLOUR_K)))
        (folder / "intrinsic" / "intrinsic_depth.txt").write_text(_matrix_text(_intrinsic_matrix(DEPTH_K)))
        for name in ("extrinsic_color.txt", "extrinsic_depth.txt"):
            (folder / "intrinsic" / name).write_text(_matrix_text(np.eye(4)))
    else:
        info = {
            "m_versionNumber": 4,
            "m_sensorName": "StructureSensor",
            "m_colorWidth": COLOUR_SIZE[0],
            "m_colorHeight": COLOUR_SIZE[1],
            "m_depthWidth": DEPTH_SIZE[0],
            "m_depthHeight": DEPTH_SIZE[1],
            "m_depthShift": 1000,
            "m_calibrationColorIntrinsic": " ".join(f"{v:g}" for v in _intrinsic_matrix(COLOUR_K).ravel())
            + " ",
            "m_calibrationColorExtrinsic": " ".join(f"{v:g}" for v in np.eye(4).ravel()) + " ",
            "m_calibrationDepthIntrinsic": " ".join(f"{v:g}" for v in _intrinsic_matrix(DEPTH_K).ravel())
            + " ",
            "m_calibrationDepthExtrinsic": " ".join(f"{v:g}" for v in np.eye(4).ravel()) + " ",
            "m_frames.size": len(poses),
        }
        (folder / "_info.txt").write_text("".join(f"{k} = {v}\n" for k, v in info.items()))
    return scan


def write_sens(path: Path, frames: list[tuple[bytes, np.ndarray, np.ndarray]]) -> None:
    """A ``.sens`` (ScanNet's RGB-D stream) as /work/shared/formats/scannet.md lays it out, little-endian:
    the header (uint32 version 4, uint64 name length + name, 4 float32[16] calibrations, int32 colour and
    depth compression 2 = jpeg and 1 = zlib_ushort, uint32 colour w h and depth w h, float32 depth_shift
    1000, uint64 frame count); per frame (``frames``: JPEG bytes, uint16 depth, camera-to-world) float32[16]
    camera_to_world, uint64 colour and depth timestamps (us, 30 Hz), uint64 colour and depth byte sizes, the
    JPEG, zlib of the raw uint16 depth; then a uint64 IMU frame count and ``IMU_FRAMES`` IMU frames (five
    float64[3]: rotation rate, acceleration, magnetic field, attitude, gravity; uint64 timestamp)."""
    name = b"StructureSensor"
    header = struct.pack("<I", 4) + struct.pack("<Q", len(name)) + name
    for matrix in (_intrinsic_matrix(COLOUR_K), np.eye(4), _intrinsic_matrix(DEPTH_K), np.eye(4)):
        header += struct.pack("<16f", *matrix.ravel())
    header += (
        struct.pack("<ii", 2, 1) + struct.pack("<4I", *COLOUR_SIZE, *DEPTH_SIZE) + struct.pack("<f", 1000.0)
    )
    body = [header, struct.pack("<Q", len(frames))]
    for index, (jpeg, depth, camera_to_world) in enumerate(frames):
        packed_depth = zlib.compress(depth.astype("<u2").tobytes())
        body.append(struct.pack("<16f", *np.asarray(camera_to_world).ravel()))
        body.append(struct.pack("<QQ", 33333 * index, 33333 * index + 10))
        body.append(struct.pack("<QQ", len(jpeg), len(packed_depth)))
        body += [jpeg, packed_depth]
    body.append(struct.pack("<Q", IMU_FRAMES))
    for k in range(IMU_FRAMES):
        body.append(struct.pack("<15dQ", *np.linspace(-1.0, 1.0, 15) * (k + 1), 10000 * k))
    path.write_bytes(b"".join(body))
