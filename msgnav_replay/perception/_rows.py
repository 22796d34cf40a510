"""Reductions of narrow arrays (points [N, 3], cells [N, 2]) one column at a time.

numpy reduces such an array along its long axis, or across its short one, with an inner loop of two or
three elements per row: ten to twenty times slower than one pass over each column. Each function here
gives exactly the value of the numpy expression its docstring names (a test compares them on random
arrays).
"""

from __future__ import annotations

import numpy as np


def column_min(array: np.ndarray) -> np.ndarray:
    """``array.min(axis=0)`` of a 2D array."""
    return np.array([array[:, column].min() for column in range(array.shape[1])], dtype=array.dtype)


def column_max(array: np.ndarray) -> np.ndarray:
    """``array.max(axis=0)`` of a 2D array."""
    return np.array([array[:, column].max() for column in range(array.shape[1])], dtype=array.dtype)


def column_summary(array: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(``array.mean(axis=0, dtype=np.float64)``, ``array.min(axis=0)``, ``array.max(axis=0)``) of a non-empty
    2D array, all three float64 (exact: a float32 is a float64), from one float64 copy of the columns, each
    then reduced along its length: the sum in row order (as that mean adds the rows one after another, which
    a cumulative sum reproduces; a column's own sum would add pairwise), divided by the rows."""
    columns = np.ascontiguousarray(array.T, dtype=np.float64)
    return np.cumsum(columns, axis=1)[:, -1] / len(array), columns.min(axis=1), columns.max(axis=1)


def last_axis_all(array: np.ndarray) -> np.ndarray:
    """``array.all(axis=-1)`` of a boolean array."""
    result = array[..., 0].copy()
    for index in range(1, array.shape[-1]):
        result &= array[..., index]
    return result


def finite_rows(array: np.ndarray) -> np.ndarray:
    """``np.isfinite(array).all(axis=-1)``: which points (the last axis their coordinates) are finite."""
    return last_axis_all(np.isfinite(array))


def row_norms(vectors: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(vectors, axis=-1)`` of real vectors: sqrt((x_0^2 + x_1^2) + x_2^2 ...), added in that
    order."""
    squares = vectors[..., 0] * vectors[..., 0]
    for index in range(1, vectors.shape[-1]):
        squares += vectors[..., index] * vectors[..., index]
    return np.sqrt(squares)


def last_axis_max(array: np.ndarray) -> np.ndarray:
    """``array.max(axis=-1)``."""
    result = array[..., 0].copy()
    for index in range(1, array.shape[-1]):
        np.maximum(result, array[..., index], out=result)
    return result
