"""Frontiers of the explored area and their frontier images (paper section 3.3, as in 3D-Mem).

A frontier cell is a free cell of the explored grid with an unknown 4-neighbour.
Frontier cells are clustered into 8-connected components; components with
fewer than ``frontier_min_cells`` cells are dropped. Each frontier's image is
the stored view that best looks toward it: among the views whose horizontal
field of view contains the frontier's position, the nearest camera, then the
smallest angle between its viewing direction and the frontier.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

FREE, OCCUPIED, UNKNOWN = 1, 2, 0
"""Cell states of the explored grid (uint8)."""

_FOUR_NEIGHBOURS = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
_EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class StoredView:
    """Where a stored frame looked from, on the floor plane."""

    frame_id: int
    camera_xz: np.ndarray
    """float64 [2] camera position (x, z)."""
    forward_xz: np.ndarray
    """float64 [2] unit viewing direction (camera z axis) on the floor plane; zero if looking down."""
    half_hfov: float
    """Half the horizontal field of view, atan(width / (2 fx)) (rad)."""


@dataclass(frozen=True)
class Frontier:
    """A cluster of frontier cells."""

    index: int
    """Position in the list returned for this query (nearest to the agent first)."""
    position: np.ndarray
    """float64 [3] floor point: the frontier cell nearest the cluster's centroid."""
    cells: np.ndarray
    """int64 [n, 2] (row, col) cells of the explored grid."""
    size: int
    """Number of cells."""
    frame_id: int | None
    """The stored view that best looks toward it; None when there is no stored view."""


def frontier_mask(states: np.ndarray) -> np.ndarray:
    """bool [H, W]: free cells with at least one unknown 4-neighbour (cells off the grid are not unknown)."""
    unknown_nearby = ndimage.binary_dilation(states == UNKNOWN, structure=_FOUR_NEIGHBOURS, border_value=0)
    return (states == FREE) & unknown_nearby


def frontier_clusters(states: np.ndarray, min_cells: int) -> list[np.ndarray]:
    """Frontier cells grouped in 8-connected components of at least ``min_cells`` cells, each int64 [n, 2]
    sorted row-major; components ordered by their first cell."""
    labels, count = ndimage.label(frontier_mask(states), structure=_EIGHT_CONNECTED)
    if count == 0:
        return []
    cells = np.argwhere(labels > 0)  # row-major, so each component's cells come out sorted
    component = labels[cells[:, 0], cells[:, 1]]
    order = np.argsort(component, kind="stable")
    groups = np.split(cells[order], np.cumsum(np.bincount(component, minlength=count + 1)[1:])[:-1])
    kept = [group for group in groups if len(group) >= min_cells]
    return sorted(kept, key=lambda group: (int(group[0, 0]), int(group[0, 1])))


def best_view(target_xz: np.ndarray, views: Mapping[int, StoredView]) -> int | None:
    """The view that best looks toward ``target_xz``: views with the target inside their horizontal field
    of view first, then by camera distance (to 1e-6 m), then by angle |acos(f . w / |w|)|, then frame id."""
    if not views:
        return None
    ids = np.array(sorted(views), dtype=np.int64)
    cameras = np.stack([views[i].camera_xz for i in ids])
    forwards = np.stack([views[i].forward_xz for i in ids])
    half_hfov = np.array([views[i].half_hfov for i in ids])
    offset = np.asarray(target_xz, dtype=np.float64) - cameras
    distance = np.linalg.norm(offset, axis=1)
    cosine = np.einsum("ij,ij->i", forwards, offset) / np.maximum(distance, 1e-9)
    angle = np.arccos(np.clip(cosine, -1.0, 1.0))
    outside = angle > half_hfov
    order = np.lexsort((ids, angle, np.round(distance, 6), outside))
    return int(ids[order[0]])
