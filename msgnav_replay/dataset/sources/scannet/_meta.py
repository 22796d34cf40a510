"""ScanNet's text files: the scan's meta ``sceneXXXX_YY.txt``, 4x4 matrix files (intrinsics, poses) and
the conversion of its z-up world into the format's y-up one.

Meta lines are ``key = value``. ``axisAlignment`` (16 numbers, row-major) maps the raw scan to its
aligned frame, ``aligned = A @ [x y z 1]``, and applies to the mesh and the camera poses alike (a test
scan has none: the identity). Poses are camera-to-world with OpenCV camera axes in the scan's z-up
world; lost tracking leaves all 16 numbers ``-inf`` (some exports write NaN).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..._lfs import reject_lfs_pointer
from ...build import SourceError

Z_UP_TO_Y_UP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""A rotation of -90 degrees about x: (x, y, z) z-up -> (x, z, -y) y-up (determinant +1)."""

RIGID_TOLERANCE = 1e-3
"""A pose whose rotation is further than this from orthonormal (max |R^T R - I|) is not a camera pose.
ScanNet prints poses with 6 decimals, about 1e-6 off."""


def read_key_values(path: Path) -> dict[str, str]:
    """``key = value`` lines (split at the first ' = '); blank lines skipped."""
    reject_lfs_pointer(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise SourceError(path, f"unreadable ({error})") from None
    values = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, separator, value = line.partition(" = ")
        if not separator:
            key, separator, value = line.partition("=")
        if not separator or not key.strip():
            raise SourceError(path, f"line {number} is not 'key = value': {line.strip()!r}")
        values[key.strip()] = value.strip()
    return values


def parse_matrix(text: str, *, file: Path, field: str | None = None) -> np.ndarray:
    """float64 [4, 4] from 16 whitespace-separated numbers, row-major (inf and nan allowed)."""
    words = text.split()
    try:
        numbers = [float(word) for word in words]
    except ValueError:
        raise SourceError(file, f"expected 16 numbers, got {text.strip()[:60]!r}", field=field) from None
    if len(numbers) != 16:
        raise SourceError(file, f"expected 16 numbers (a 4x4 matrix), got {len(numbers)}", field=field)
    return np.array(numbers, dtype=np.float64).reshape(4, 4)


def read_matrix(path: Path) -> np.ndarray:
    """A 4x4 matrix file (``pose/N.txt``, ``intrinsic/*.txt``)."""
    reject_lfs_pointer(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise SourceError(path, f"unreadable ({error})") from None
    return parse_matrix(text, file=path)


def axis_alignment(meta: dict[str, str], path: Path) -> np.ndarray:
    """The meta's ``axisAlignment`` as 4x4, the identity when absent; refused if not rigid."""
    if "axisAlignment" not in meta:
        return np.eye(4)
    matrix = parse_matrix(meta["axisAlignment"], file=path, field="axisAlignment")
    if pose_problem(matrix) is not None:
        raise SourceError(path, f"not a rigid transform ({pose_problem(matrix)})", field="axisAlignment")
    return matrix


def pose_problem(pose: np.ndarray) -> str | None:
    """Why a 4x4 camera-to-world pose cannot be used: non-finite (lost tracking), or not rigid; else None."""
    if not np.isfinite(pose).all():
        return "invalid pose (-inf/NaN, lost tracking)"
    rotation = pose[:3, :3]
    if (
        np.abs(rotation.T @ rotation - np.eye(3)).max() > RIGID_TOLERANCE
        or np.linalg.det(rotation) <= 0
        or np.abs(pose[3] - (0.0, 0.0, 0.0, 1.0)).max() > RIGID_TOLERANCE
    ):
        return "pose not rigid"
    return None


def to_y_up(transform: np.ndarray, alignment: np.ndarray) -> np.ndarray:
    """A z-up scan transform (camera-to-world) in the format's y-up world: Z_UP_TO_Y_UP @ A @ T, with the
    rotation made exactly orthonormal (the nearest rotation, U V^T of its SVD)."""
    result = Z_UP_TO_Y_UP @ alignment @ transform
    u, _, vt = np.linalg.svd(result[:3, :3])
    result[:3, :3] = u @ vt
    result[3] = (0.0, 0.0, 0.0, 1.0)
    return result


def points_to_y_up(points: np.ndarray, alignment: np.ndarray) -> np.ndarray:
    """Scan points [N, 3] (z-up, raw frame) in the y-up world: (Z_UP_TO_Y_UP @ A @ [p 1])[:3]."""
    transform = Z_UP_TO_Y_UP @ alignment
    return points @ transform[:3, :3].T + transform[:3, 3]


def intrinsics(matrix: np.ndarray, *, file: Path) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) from the top-left 3x3 of a 4x4 intrinsic matrix; refused unless fx, fy > 0."""
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise SourceError(file, f"not a camera intrinsic matrix (fx={fx}, fy={fy}, cx={cx}, cy={cy})")
    return float(fx), float(fy), float(cx), float(cy)


_ROOMS = {
    "Apartment": None,
    "Misc.": None,
    "ComputerCluster": "computer cluster",
    "Copy/Mail Room": "copy room",
    "Mailboxes": "mailroom",
    "Storage/Basement/Garage": "storage room",
}
"""Scene types whose room is not the type's first name in lower case (Apartment and Misc. name none)."""


def room_of_scene_type(scene_type: str | None) -> str | None:
    """The room a scan's ``sceneType`` names: 'Bedroom / Hotel' -> 'bedroom', 'Living room / Lounge' ->
    'living room'; None for 'Apartment' (many rooms), 'Misc.' or no type."""
    if not scene_type:
        return None
    if scene_type in _ROOMS:
        return _ROOMS[scene_type]
    return scene_type.split("/")[0].strip().lower() or None
