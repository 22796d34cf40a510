"""A ScanNet ``.sens`` RGB-D stream (version 4), the scan's frames as downloaded, read without SensReader.

Layout (little-endian; SensReader ``SensorData.py load``, ``sensorData.h saveToFile``):

- header: uint32 version (4); uint64 name length and the sensor name; float32[16] x 4 row-major
  intrinsic_color, extrinsic_color, intrinsic_depth, extrinsic_depth; int32 colour compression
  (2 = jpeg; 0 raw, 1 png), int32 depth compression (1 = zlib_ushort; 0 raw_ushort, 2 occi_ushort);
  uint32 colour width, height, depth width, height; float32 depth_shift; uint64 frame count;
- per frame: float32[16] camera_to_world (all -inf: lost tracking); uint64 colour and depth timestamps
  (microseconds); uint64 colour and depth byte sizes; the colour JPEG bytes; zlib of the raw uint16 depth
  (height x width, little-endian, ``metres = value / depth_shift``);
- then a uint64 count of IMU frames and the IMU frames, which are not read.

Opening reads the header and every frame header in turn (the byte sizes of a frame give where the next
one starts), seeking past the image bytes, so a 1-4 GB stream is never loaded; a frame's images are read
and decoded only when they are asked for. The extrinsics are not applied (the images are registered).
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from ..._lfs import reject_lfs_pointer
from ...build import SourceError
from ._meta import intrinsics

VERSION = 4
JPEG, ZLIB_USHORT = 2, 1
COLOUR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {-1: "unknown", 0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
_MAX_NAME = 1 << 16
"""A longer sensor name means the header is not a .sens header."""
_CALIBRATION = struct.Struct("<64f")
_SETTINGS = struct.Struct("<2i4IfQ")
"""Compression types, sizes, depth_shift, frame count."""
_FRAME = struct.Struct("<16f4Q")
"""camera_to_world, timestamps, byte sizes."""


@dataclass(frozen=True)
class SensHeader:
    colour: tuple[float, float, float, float]
    depth: tuple[float, float, float, float]
    """(fx, fy, cx, cy) of intrinsic_color and intrinsic_depth."""
    colour_size: tuple[int, int]
    depth_size: tuple[int, int]
    depth_shift: float


@dataclass(frozen=True)
class SensFrame:
    """One frame of a ``.sens``: its pose and where its images' bytes lie."""

    file: Path
    header: SensHeader
    index: int
    """Its position in the stream (the frame number SensReader's export gives it)."""
    camera_to_world: np.ndarray
    colour_at: int
    colour_bytes: int
    depth_bytes: int

    def where(self, part: str) -> Path:
        """What an error about its ``part`` (colour, depth, pose) names: ``FILE.sens:frame N part``."""
        return Path(f"{self.file}:frame {self.index} {part}")

    def read_pose(self) -> np.ndarray:
        """float64 [4, 4] camera-to-world as stored."""
        return self.camera_to_world

    def _read(self, offset: int, size: int) -> bytes:
        with open(self.file, "rb") as stream:
            stream.seek(offset)
            data = stream.read(size)
        if len(data) != size:
            raise SourceError(self.file, f"truncated: frame {self.index} ends early")
        return data

    def read_colour(self) -> np.ndarray:
        """uint8 RGB [H, W, 3], the decoded JPEG; it must have the header's colour size."""
        data = np.frombuffer(self._read(self.colour_at, self.colour_bytes), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(self.where("colour"), "not a JPEG image")
        _check_size(self.where("colour"), image, self.header.colour_size)
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def read_depth(self) -> np.ndarray:
        """uint16 [H, W] as stored: the zlib-inflated little-endian values at the header's depth size."""
        data = self._read(self.colour_at + self.colour_bytes, self.depth_bytes)
        try:
            raw = zlib.decompress(data)
        except zlib.error as error:
            raise SourceError(self.where("depth"), f"not zlib data ({error})") from None
        width, height = self.header.depth_size
        if len(raw) != 2 * width * height:
            raise SourceError(
                self.where("depth"),
                f"holds {len(raw)} bytes, {width}x{height} uint16 take {2 * width * height}",
            )
        return np.frombuffer(raw, dtype="<u2").reshape(height, width).astype(np.uint16)


def _check_size(where: Path, image: np.ndarray, size: tuple[int, int]) -> None:
    if (image.shape[1], image.shape[0]) != size:
        raise SourceError(where, f"is {image.shape[1]}x{image.shape[0]}, the header says {size[0]}x{size[1]}")


def _read_exactly(stream: BinaryIO, size: int, path: Path, what: str) -> bytes:
    data = stream.read(size)
    if len(data) != size:
        raise SourceError(path, f"truncated: the file ends in {what}")
    return data


def _read_header(stream: BinaryIO, path: Path, file_size: int) -> tuple[SensHeader, int]:
    """The header and the declared frame count; a SourceError naming the field for anything wrong."""
    (version,) = struct.unpack("<I", _read_exactly(stream, 4, path, "the header"))
    if version != VERSION:
        raise SourceError(path, f"version {version}, only version {VERSION} is read", field="version")
    (name_length,) = struct.unpack("<Q", _read_exactly(stream, 8, path, "the header"))
    if name_length > _MAX_NAME:
        raise SourceError(path, f"{name_length} bytes: not a .sens header", field="sensor name length")
    _read_exactly(stream, name_length, path, "the header")
    calibration = np.array(_CALIBRATION.unpack(_read_exactly(stream, _CALIBRATION.size, path, "the header")))
    settings = _SETTINGS.unpack(_read_exactly(stream, _SETTINGS.size, path, "the header"))
    colour_type, depth_type, colour_w, colour_h, depth_w, depth_h, depth_shift, frames = settings
    if colour_type != JPEG:
        name = COLOUR_COMPRESSION.get(colour_type, "not a known type")
        raise SourceError(path, f"{colour_type} ({name}); only 2 (jpeg) is read", field="colour compression")
    if depth_type != ZLIB_USHORT:
        name = DEPTH_COMPRESSION.get(depth_type, "not a known type")
        raise SourceError(
            path, f"{depth_type} ({name}); only 1 (zlib_ushort) is read", field="depth compression"
        )
    for field, value in (
        ("colour width", colour_w),
        ("colour height", colour_h),
        ("depth width", depth_w),
        ("depth height", depth_h),
    ):
        if value == 0:
            raise SourceError(path, "is 0", field=field)
    if not (np.isfinite(depth_shift) and depth_shift > 0):
        raise SourceError(path, f"must be positive, got {depth_shift}", field="depth_shift")
    if frames * _FRAME.size > file_size:
        raise SourceError(
            path,
            f"truncated: {frames} frames take {frames * _FRAME.size} bytes or more, the file has {file_size}",
            field="number of frames",
        )
    if frames == 0:
        raise SourceError(path, "is 0: the stream holds no frame", field="number of frames")
    matrices = calibration.reshape(4, 4, 4)
    header = SensHeader(
        colour=_intrinsics(matrices[0], path, "intrinsic_color"),
        depth=_intrinsics(matrices[2], path, "intrinsic_depth"),
        colour_size=(colour_w, colour_h),
        depth_size=(depth_w, depth_h),
        depth_shift=float(depth_shift),
    )
    return header, frames


def _intrinsics(matrix: np.ndarray, path: Path, field: str) -> tuple[float, float, float, float]:
    try:
        return intrinsics(matrix, file=path)
    except SourceError as error:
        raise SourceError(path, error.message, field=field) from None


def read_sens(path: Path) -> tuple[SensHeader, tuple[SensFrame, ...]]:
    """The header and every frame (pose and byte offsets) of a ``.sens``, images left unread; a one-line
    SourceError for a wrong version, a bad header or a file that ends mid-frame."""
    reject_lfs_pointer(path)
    try:
        file_size = os.path.getsize(path)
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as error:
        raise SourceError(path, f"unreadable ({error})") from None
    with stream:
        header, count = _read_header(stream, path, file_size)
        frames = []
        for index in range(count):
            values = _FRAME.unpack(_read_exactly(stream, _FRAME.size, path, f"frame {index} of {count}"))
            colour_bytes, depth_bytes = values[18], values[19]
            colour_at = stream.tell()
            end = colour_at + colour_bytes + depth_bytes
            if end > file_size:
                raise SourceError(
                    path, f"truncated: frame {index} of {count} needs {end} bytes, the file has {file_size}"
                )
            frames.append(
                SensFrame(
                    file=path,
                    header=header,
                    index=index,
                    camera_to_world=np.array(values[:16], dtype=np.float64).reshape(4, 4),
                    colour_at=colour_at,
                    colour_bytes=colour_bytes,
                    depth_bytes=depth_bytes,
                )
            )
            stream.seek(end)
    return header, tuple(frames)
