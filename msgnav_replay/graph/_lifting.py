"""A frame's detections lifted to world points, ready for association (paper 3.2, after ConceptGraphs).

Each mask is cropped to its pixel box and back-projected every ``stride``
pixels with the frame's depth and pose (points outside the depth range or not
finite are dropped), then voxel down-sampled and denoised (the largest DBSCAN
cluster is kept). A frame that cannot be lifted (no depth, all-zero depth,
non-finite pose or intrinsics) and a detection that cannot (wrong mask size,
non-finite feature, empty mask, no valid depth) are reported by reason, never
raised; too few points after denoising is a rejection by design, and so are the admission filters of the
public code (``graph.background_categories``, ``max_box_fraction``, ``inclusion_radius``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..config import GraphConfig
from ..dataset import Frame
from ..perception import Detection, largest_clusters, lift_mask, voxel_downsample_clouds
from ..perception._rows import finite_rows, row_norms
from ._objects import Box


@dataclass
class LiftedDetection:
    """A detection with its world points, ready for association."""

    points: np.ndarray
    category: str
    confidence: float
    feature: np.ndarray | None
    room: str | None
    box: Box


@dataclass(frozen=True)
class Rejection:
    """Why a detection was not lifted."""

    reason: str
    bad_input: bool
    """True for bad input (counted as a warning), False for a rejection by design (too few points)."""


@dataclass(frozen=True)
class LiftedFrame:
    """A frame's detections lifted (:func:`lift_detections`), or why the frame cannot be lifted."""

    problem: str | None = None
    """Why the frame cannot be lifted (:func:`frame_problem`); then nothing else is set."""
    detections: tuple[LiftedDetection, ...] = ()
    bad_input: tuple[str, ...] = ()
    """The reasons of the detections rejected as bad input, in detection order (counted as warnings)."""
    filtered: tuple[str, ...] = ()
    """The reasons of the detections rejected by design (too few points), in detection order."""


def frame_problem(frame: Frame) -> str | None:
    """Why a frame cannot be lifted (no depth, all-zero depth, non-finite pose or intrinsics), or None."""
    record = frame.record
    if frame.depth is None:
        return "frame without depth"
    if frame.depth.ndim != 2 or frame.depth.size == 0:
        return "depth image is not a 2D array"
    if not np.any(frame.depth > 0):
        return "frame with all-zero depth"
    pose = np.asarray(record.pose)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return "pose with NaN or inf"
    intrinsics = np.array([record.fx, record.fy, record.cx, record.cy], dtype=np.float64)
    if not np.all(np.isfinite(intrinsics)) or record.fx <= 0 or record.fy <= 0:
        return "invalid intrinsics"
    return None


def automatic_stride(depth_m: np.ndarray, focal_px: float, voxel_size: float) -> int:
    """s = max(1, floor(voxel * f / (2 z_med))): a step of s pixels spans at most half a voxel at the median
    of the valid depths given (m)."""
    valid = depth_m[depth_m > 0]
    if len(valid) == 0:
        return 1
    return max(1, int(voxel_size * focal_px / (2.0 * float(median(valid)))))


def median(values: np.ndarray) -> float | np.floating:
    """``np.median`` of a non-empty 1D float array without NaN, without its general machinery: the middle
    value after a partition, or for an even count the two middle values added and halved in the array's
    dtype (as ``np.mean`` of the two does)."""
    if values.dtype.kind != "f":
        return np.median(values)
    half = len(values) // 2
    if len(values) % 2:
        return np.partition(values, half)[half]
    low, high = np.partition(values, [half - 1, half])[half - 1 : half + 1]
    return (low + high) / 2


def crop_intrinsics(fx: float, fy: float, cx: float, cy: float, x0: int, y0: int, stride: int) -> np.ndarray:
    """K of the crop starting at pixel (x0, y0) sampled every ``stride`` pixels: pixel (u', v') of the crop is
    (x0 + s u', y0 + s v'), so fx' = fx / s, cx' = (cx - x0) / s (and likewise for y)."""
    return np.array(
        [[fx / stride, 0.0, (cx - x0) / stride], [0.0, fy / stride, (cy - y0) / stride], [0.0, 0.0, 1.0]]
    )


def pixel_box(mask: np.ndarray) -> Box | None:
    """Pixel box (x0, y0, x1, y1) of a boolean mask's true pixels, x1/y1 exclusive; None when it has none.

    The box of ``perception.mask_box``, with the columns scanned only within the mask's rows (half the time
    of an emptiness check plus that function on a 640x480 frame). A contiguous mask whose rows are a whole
    number of 8-byte words is read a word (eight pixels) at a time: a row holds a pixel if one of its words
    is not zero, a column if its byte in the OR of the rows' words is."""
    words = mask.view(np.uint64) if mask.flags.c_contiguous and mask.shape[1] % 8 == 0 else mask
    rows = np.flatnonzero(words.any(axis=1))
    if len(rows) == 0:
        return None
    if words is mask:
        cols = np.flatnonzero(mask[rows[0] : rows[-1] + 1].any(axis=0))
    else:
        cols = np.flatnonzero(np.bitwise_or.reduce(words[rows[0] : rows[-1] + 1], axis=0).view(bool))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def box_fraction(box: Box, shape: tuple[int, ...]) -> float:
    """Share of the image a pixel box covers: (x1 - x0) (y1 - y0) / (H W)."""
    x0, y0, x1, y1 = box
    return (x1 - x0) * (y1 - y0) / float(shape[0] * shape[1])


def median_distance(points: np.ndarray, camera: np.ndarray) -> float:
    """Median Euclidean distance (m) of world points [N, 3] from the camera centre [3]."""
    return float(median(row_norms(points - camera[None, :])))


def lift_box(frame: Frame, mask: np.ndarray, box: Box, config: GraphConfig) -> np.ndarray:
    """World points of the mask inside its box, every ``stride`` pixels (automatic: from the detection's
    median depth), finite and in the depth range (the finite rows picked only when the points' sum is not
    finite: an inf or NaN makes it so, and a back-projection of valid depths rarely has one)."""
    record = frame.record
    x0, y0, x1, y1 = box
    mask_crop, depth_crop = mask[y0:y1, x0:x1], frame.depth[y0:y1, x0:x1]
    stride = config.lift_stride
    if stride is None:
        sample_mask = mask_crop[::4, ::4]
        sample = depth_crop[::4, ::4][sample_mask] if sample_mask.any() else depth_crop[mask_crop]
        stride = automatic_stride(sample, min(record.fx, record.fy), config.voxel_size)
    intrinsics = crop_intrinsics(record.fx, record.fy, record.cx, record.cy, x0, y0, stride)
    points = lift_mask(
        mask_crop[::stride, ::stride],
        depth_crop[::stride, ::stride],
        intrinsics,
        record.pose,
        depth_min=config.depth_min,
        depth_max=config.depth_max,
    )
    with np.errstate(over="ignore", invalid="ignore"):  # an inf or NaN among the points makes the sum so
        finite = np.isfinite(points.sum())
    return points if finite else points[finite_rows(points)]


def lift_detections(frame: Frame, detections: Sequence[Detection], config: GraphConfig) -> LiftedFrame:
    """Each detection's denoised world points with its label, or why it has none (frame already checked by
    :func:`frame_problem`): those that lift, in order, and the reasons of those that do not.

    Each detection is checked and back-projected alone (:func:`detection_points`); the voxel down-sampling
    and the DBSCAN of all of them run at once (``perception.voxel_downsample_clouds``, ``largest_clusters``),
    each cloud on its own."""
    outcomes: list[LiftedDetection | Rejection | None] = []
    lifted: list[tuple[Detection, Box, np.ndarray]] = []
    for detection in detections:
        points = detection_points(frame, detection, config)
        outcomes.append(points if isinstance(points, Rejection) else None)
        if not isinstance(points, Rejection):
            lifted.append((detection, *points))
    clouds = voxel_downsample_clouds([points for _, _, points in lifted], config.voxel_size)
    clusters = iter(largest_clusters(clouds, config.dbscan_eps, config.dbscan_min_points))
    admitted = iter(admit(frame, detection, box, next(clusters), config) for detection, box, _ in lifted)
    outcomes = [next(admitted) if outcome is None else outcome for outcome in outcomes]
    bad_input = tuple(o.reason for o in outcomes if isinstance(o, Rejection) and o.bad_input)
    filtered = tuple(o.reason for o in outcomes if isinstance(o, Rejection) and not o.bad_input)
    kept = tuple(o for o in outcomes if isinstance(o, LiftedDetection))
    return LiftedFrame(detections=kept, bad_input=bad_input, filtered=filtered)


def detection_points(
    frame: Frame, detection: Detection, config: GraphConfig
) -> tuple[Box, np.ndarray] | Rejection:
    """A detection's pixel box and its world points before denoising (:func:`lift_box`), or why it has
    none."""
    mask = np.asarray(detection.mask)
    if mask.shape != frame.depth.shape:
        return Rejection("mask size does not match the image", bad_input=True)
    if detection.feature is not None and not np.all(np.isfinite(detection.feature)):
        return Rejection("feature with NaN or inf", bad_input=True)
    mask = mask if mask.dtype == bool else mask != 0
    if detection.category in config.background_categories:
        return Rejection("background category", bad_input=False)
    box = pixel_box(mask)
    if box is None:
        return Rejection("empty mask", bad_input=True)
    if config.max_box_fraction is not None and box_fraction(box, mask.shape) > config.max_box_fraction:
        return Rejection("box over max_box_fraction of the image", bad_input=False)
    points = lift_box(frame, mask, box, config)
    if len(points) == 0:
        return Rejection("detection without valid depth", bad_input=True)
    return box, points


def admit(
    frame: Frame, detection: Detection, box: Box, points: np.ndarray, config: GraphConfig
) -> LiftedDetection | Rejection:
    """The detection with its denoised points, unless they are too few or beyond the inclusion radius."""
    if len(points) < config.min_points:
        return Rejection("too few points after denoising", bad_input=False)
    radius = config.inclusion_radius
    if radius is not None and median_distance(points, frame.record.pose[:3, 3]) > radius:
        return Rejection("beyond the inclusion radius", bad_input=False)
    feature = None if detection.feature is None else np.asarray(detection.feature, dtype=np.float32)
    return LiftedDetection(
        points, detection.category, float(detection.confidence), feature, detection.room, box
    )
