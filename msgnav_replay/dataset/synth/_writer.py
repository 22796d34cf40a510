"""Deterministic writing of dataset files: the same inputs give the same bytes.

Tables are built with the schemas of ``dataset/_schema.py`` and written with
fixed parquet settings; images with fixed encoder parameters; the nav map as a
zip whose entries carry a fixed timestamp; JSON with a fixed key order.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

_FIXED_TIME = (1980, 1, 1, 0, 0, 0)


def write_table(path: Path, rows: list[dict], schema: pa.Schema) -> None:
    """Rows -> parquet with the given schema (zstd, no statistics that vary, one row group)."""
    table = pa.Table.from_pylist(rows, schema=schema)
    pq.write_table(table, path, compression="zstd", compression_level=9, row_group_size=max(1, len(rows)))


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An .npz readable by numpy.load, with entries in name order and a fixed timestamp."""
    with zipfile.ZipFile(path, "w") as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, buffer.getvalue(), compresslevel=9)


def write_png(path: Path, image: np.ndarray) -> None:
    """uint8 RGB [H, W, 3] or uint16 [H, W] -> PNG at zlib level 6 (level 9: 5x slower, ~8% smaller)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 6]):
        raise OSError(f"could not write {path}")


def write_jpeg(path: Path, rgb: np.ndarray, quality: int) -> None:
    """uint8 RGB -> baseline JPEG at a fixed quality (no optimisation passes that could vary)."""
    params = [
        cv2.IMWRITE_JPEG_QUALITY,
        quality,
        cv2.IMWRITE_JPEG_OPTIMIZE,
        0,
        cv2.IMWRITE_JPEG_PROGRESSIVE,
        0,
    ]
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
        raise OSError(f"could not write {path}")


def write_json(path: Path, value: dict) -> None:
    path.write_text(json.dumps(value, indent=2) + "\n")


def write_jsonl(path: Path, lines: list[dict]) -> None:
    path.write_text("".join(json.dumps(line, separators=(", ", ": ")) + "\n" for line in lines))
