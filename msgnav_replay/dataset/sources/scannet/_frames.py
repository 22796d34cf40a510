"""A scan's recorded frames: where they are (the downloaded ``.sens`` or one of two exporter layouts) and
their conversion to the output camera.

Layouts: the ``<scan id>.sens`` stream as downloaded (``_sens``), or ScanNet's SensReader export of it:

- python ``reader.py``: ``color/N.jpg``, ``depth/N.png`` (16-bit), ``pose/N.txt``, and
  ``intrinsic/intrinsic_color.txt`` / ``intrinsic_depth.txt``; N unpadded, sorted numerically;
- c++ ``saveToImages``: ``frame-000000.color.jpg``, ``frame-000000.depth.pgm`` (16-bit PGM),
  ``frame-000000.pose.txt`` and ``_info.txt`` (``m_calibrationColorIntrinsic``,
  ``m_calibrationDepthIntrinsic``, ``m_depthShift``), in the scan folder or one folder below it.

An export, when there is one, is read rather than the ``.sens`` (it is what the user made of it). Each
frame (:class:`Frame`) gives its pose and images alike whatever its layout.

Depth values are z-depth, ``metres = value / depth_shift`` (1000: millimetres), 0 = no measurement.
Colour and depth are registered (same centre and field of view, different intrinsics; the extrinsic
files are not applied). The output camera is the depth camera resized to the output size: a pixel
(u', v') of it is the depth pixel u_d = (u' + 0.5) Wd / W' - 0.5 (likewise v), whose ray meets the colour
image at u_c = fx_c (u_d - cx_d) / fx_d + cx_c. Colour is resampled bilinearly along that map (after an
area shrink when it is much larger); depth and the 2-D instance exports (at colour resolution) by nearest
neighbour only. The intrinsics scale accordingly: fx' = fx_d W' / Wd, cx' = (cx_d + 0.5) W' / Wd - 0.5.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..._lfs import reject_lfs_pointer
from ...build import RecordedImages, SourceError
from ._meta import intrinsics, parse_matrix, read_key_values, read_matrix
from ._sens import read_sens

Intrinsics = tuple[float, float, float, float]
"""(fx, fy, cx, cy) in pixels."""

_PYTHON_NAME = re.compile(r"^(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)
_CPP_NAME = re.compile(r"^frame-(\d+)\.color\.(jpg|jpeg|png)$", re.IGNORECASE)
EXPECTED_LAYOUTS = (
    "the downloaded <scan id>.sens, or its export: color/N.jpg, depth/N.png, pose/N.txt and intrinsic/ "
    "(SensReader/python reader.py --export_color_images "
    "--export_depth_images --export_poses --export_intrinsics), or frame-NNNNNN.color.jpg, .depth.pgm, "
    ".pose.txt with _info.txt (SensReader/c++)"
)


class Frame(Protocol):
    """One recorded frame, wherever it is stored."""

    @property
    def index(self) -> int:
        """Its frame number (its position in the recording)."""

    def where(self, part: str) -> Path:
        """What an error about its ``part`` (colour, depth, pose) names."""

    def read_pose(self) -> np.ndarray:
        """float64 [4, 4] camera-to-world as stored (z-up raw frame; -inf when tracking was lost)."""

    def read_colour(self) -> np.ndarray:
        """uint8 RGB [H, W, 3]."""

    def read_depth(self) -> np.ndarray:
        """uint16 [H, W] as stored."""


@dataclass(frozen=True)
class FrameFiles:
    """A frame of a SensReader export: three files."""

    index: int
    """The frame number of the export (its position in the recording)."""
    colour: Path
    depth: Path
    pose: Path

    def where(self, part: str) -> Path:
        return {"colour": self.colour, "depth": self.depth, "pose": self.pose}[part]

    def read_pose(self) -> np.ndarray:
        return read_matrix(self.pose)

    def read_colour(self) -> np.ndarray:
        return read_colour(self.colour)

    def read_depth(self) -> np.ndarray:
        return read_depth(self.depth)


@dataclass(frozen=True)
class Export:
    """A scan's recorded frames and their calibration."""

    layout: str
    frames: tuple[Frame, ...]
    """Sorted by index."""
    colour: Intrinsics
    depth: Intrinsics
    depth_shift: float
    source: Path
    """What an error about the frames as a whole names (the export's folder, the .sens)."""


def _require(path: Path) -> Path:
    if not path.is_file():
        raise SourceError(path, "missing (the export is partial)")
    return path


def _python_export(scan_dir: Path) -> Export:
    frames = []
    for path in (scan_dir / "color").iterdir():
        match = _PYTHON_NAME.match(path.name)
        if match:
            index = int(match.group(1))
            frames.append(
                FrameFiles(
                    index,
                    path,
                    _require(scan_dir / "depth" / f"{index}.png"),
                    _require(scan_dir / "pose" / f"{index}.txt"),
                )
            )
    colour_file = _require(scan_dir / "intrinsic" / "intrinsic_color.txt")
    depth_file = _require(scan_dir / "intrinsic" / "intrinsic_depth.txt")
    return Export(
        layout="SensReader/python",
        frames=tuple(sorted(frames, key=lambda f: f.index)),
        colour=intrinsics(read_matrix(colour_file), file=colour_file),
        depth=intrinsics(read_matrix(depth_file), file=depth_file),
        depth_shift=1000.0,
        source=scan_dir,
    )


def _cpp_export(folder: Path) -> Export:
    info_file = folder / "_info.txt"
    info = read_key_values(info_file)
    for key in ("m_calibrationColorIntrinsic", "m_calibrationDepthIntrinsic", "m_depthShift"):
        if key not in info:
            raise SourceError(info_file, "missing", field=key)
    try:
        depth_shift = float(info["m_depthShift"])
    except ValueError:
        raise SourceError(
            info_file, f"not a number: {info['m_depthShift']!r}", field="m_depthShift"
        ) from None
    if not depth_shift > 0:
        raise SourceError(info_file, f"must be positive, got {depth_shift}", field="m_depthShift")
    frames = []
    for path in folder.iterdir():
        match = _CPP_NAME.match(path.name)
        if match:
            stem = f"frame-{match.group(1)}"
            depth = folder / f"{stem}.depth.pgm"
            if not depth.is_file():
                depth = folder / f"{stem}.depth.png"
            frames.append(
                FrameFiles(int(match.group(1)), path, _require(depth), _require(folder / f"{stem}.pose.txt"))
            )
    colour = parse_matrix(
        info["m_calibrationColorIntrinsic"], file=info_file, field="m_calibrationColorIntrinsic"
    )
    depth = parse_matrix(
        info["m_calibrationDepthIntrinsic"], file=info_file, field="m_calibrationDepthIntrinsic"
    )
    return Export(
        layout="SensReader/c++",
        frames=tuple(sorted(frames, key=lambda f: f.index)),
        colour=intrinsics(colour, file=info_file),
        depth=intrinsics(depth, file=info_file),
        depth_shift=depth_shift,
        source=folder,
    )


def _sens_stream(path: Path) -> Export:
    header, frames = read_sens(path)
    return Export(
        layout=".sens",
        frames=frames,
        colour=header.colour,
        depth=header.depth,
        depth_shift=header.depth_shift,
        source=path,
    )


def _sens_file(scan_dir: Path, scan_id: str) -> Path | None:
    """``<scan id>.sens``, else the folder's only ``.sens`` (a renamed download); an error if it holds several
    and none is named after the scan."""
    named = scan_dir / f"{scan_id}.sens"
    if named.is_file():
        return named
    streams = sorted(scan_dir.glob("*.sens"))
    if len(streams) > 1:
        names = ", ".join(path.name for path in streams)
        raise SourceError(scan_dir, f"several .sens files ({names}) and none is {scan_id}.sens")
    return streams[0] if streams else None


def find_export(scan_dir: Path, scan_id: str) -> Export:
    """The scan's frames: its SensReader export in whichever layout is there, else its ``.sens``
    (:func:`_sens_file`); an error naming the layouts if none."""
    infos = sorted(
        [scan_dir / "_info.txt"] if (scan_dir / "_info.txt").is_file() else scan_dir.glob("*/_info.txt")
    )
    if (scan_dir / "color").is_dir():
        export = _python_export(scan_dir)
    elif infos:
        export = _cpp_export(infos[0].parent)
    elif sens := _sens_file(scan_dir, scan_id):
        export = _sens_stream(sens)
    else:
        raise SourceError(scan_dir, f"no recorded frames; expected {EXPECTED_LAYOUTS}")
    if not export.frames:
        raise SourceError(scan_dir, f"the {export.layout} export holds no colour frame")
    return export


class InstanceExport:
    """ScanNet's filtered 2-D instance projections (``instance-filt/N.png``, objectId + 1, 0 = none), from
    the unpacked folder or from the ``_2d-instance-filt.zip`` as downloaded."""

    def __init__(self, scan_dir: Path, scan_id: str):
        self.folder = scan_dir / "instance-filt"
        self.archive = scan_dir / f"{scan_id}_2d-instance-filt.zip"
        self.members: dict[int, str] = {}
        if not self.folder.is_dir() and self.archive.is_file():
            reject_lfs_pointer(self.archive)
            try:
                with zipfile.ZipFile(self.archive) as archive:
                    names = archive.namelist()
            except (OSError, zipfile.BadZipFile) as error:
                raise SourceError(self.archive, f"unreadable zip ({error})") from None
            for name in names:
                match = re.fullmatch(r"(?:.*/)?instance-filt/(\d+)\.png", name)
                if match:
                    self.members[int(match.group(1))] = name

    @property
    def available(self) -> bool:
        return self.folder.is_dir() or bool(self.members)

    def read(self, index: int) -> np.ndarray | None:
        """The frame's instance image as stored (uint8 or uint16 [Hc, Wc]), None when it has none."""
        if self.folder.is_dir():
            path = self.folder / f"{index}.png"
            if not path.is_file():
                return None
            reject_lfs_pointer(path)
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            where = path
        elif index in self.members:
            with zipfile.ZipFile(self.archive) as archive:
                data = np.frombuffer(archive.read(self.members[index]), dtype=np.uint8)
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
            where = Path(f"{self.archive}:{self.members[index]}")
        else:
            return None
        if image is None or image.ndim != 2:
            raise SourceError(where, "not a single-channel PNG of instance ids")
        return image


def read_colour(path: Path) -> np.ndarray:
    """uint8 RGB [H, W, 3]."""
    reject_lfs_pointer(path)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise SourceError(path, "unreadable colour image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path) -> np.ndarray:
    """uint16 [H, W] as stored (PNG or PGM)."""
    reject_lfs_pointer(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SourceError(path, "unreadable depth image")
    if image.dtype != np.uint16 or image.ndim != 2:
        raise SourceError(
            path, f"expected a single-channel 16-bit depth image, got {image.dtype} {image.shape}"
        )
    return image


@dataclass(frozen=True)
class Axis:
    """One image axis of the output camera: source coordinate = scale * output coordinate + offset."""

    scale: float
    offset: float

    def nearest(self, size: int, source_size: int) -> np.ndarray:
        """int64 [size]: the source pixel nearest each output pixel u, floor(scale u + offset + 0.5)
        clipped to the source."""
        position = self.scale * np.arange(size) + self.offset
        return np.clip(np.floor(position + 0.5), 0, source_size - 1).astype(np.int64)

    def resized(self, factor: float) -> Axis:
        """The same map into the source resized by ``factor``: (x + 0.5) factor - 0.5."""
        return Axis(self.scale * factor, (self.offset + 0.5) * factor - 0.5)


def depth_axis(depth_size: int, out_size: int) -> Axis:
    """Output pixel -> depth pixel: u_d = (u' + 0.5) Wd / W' - 0.5."""
    ratio = depth_size / out_size
    return Axis(ratio, 0.5 * ratio - 0.5)


def colour_axis(
    depth: Axis, focal_colour: float, centre_colour: float, focal_depth: float, centre_depth: float
) -> Axis:
    """Output pixel -> colour pixel through the depth pixel: u_c = f_c (u_d - c_d) / f_d + c_c."""
    ratio = focal_colour / focal_depth
    return Axis(ratio * depth.scale, ratio * (depth.offset - centre_depth) + centre_colour)


def output_intrinsics(
    depth: Intrinsics, depth_size: tuple[int, int], out_size: tuple[int, int]
) -> Intrinsics:
    """The depth camera's intrinsics at the output size: f' = f W' / W, c' = (c + 0.5) W' / W - 0.5."""
    (fx, fy, cx, cy), (width, height), (out_w, out_h) = depth, depth_size, out_size
    sx, sy = out_w / width, out_h / height
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


@dataclass(frozen=True)
class FrameConverter:
    """Resamples one scan's frames into the output camera (all its frames share the sizes of the first)."""

    export: Export
    colour_size: tuple[int, int]
    depth_size: tuple[int, int]
    out_size: tuple[int, int]

    def _axes(self, size: tuple[int, int]) -> tuple[Axis, Axis]:
        """Output pixel -> pixel of an image of ``size`` at colour resolution (x axis, y axis)."""
        (fx_c, fy_c, cx_c, cy_c), (fx_d, fy_d, cx_d, cy_d) = self.export.colour, self.export.depth
        x = colour_axis(depth_axis(self.depth_size[0], self.out_size[0]), fx_c, cx_c, fx_d, cx_d)
        y = colour_axis(depth_axis(self.depth_size[1], self.out_size[1]), fy_c, cy_c, fy_d, cy_d)
        return x.resized(size[0] / self.colour_size[0]), y.resized(size[1] / self.colour_size[1])

    def colour(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 RGB at the output size, registered to the depth camera (bilinear, area-shrunk first)."""
        x, y = self._axes(self.colour_size)
        shrink = min(1.0, 1.0 / max(x.scale, y.scale, 1e-9))
        if shrink < 0.75:
            size = (max(1, round(rgb.shape[1] * shrink)), max(1, round(rgb.shape[0] * shrink)))
            x, y = x.resized(size[0] / rgb.shape[1]), y.resized(size[1] / rgb.shape[0])
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        matrix = np.array([[x.scale, 0.0, x.offset], [0.0, y.scale, y.offset]])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        return cv2.warpAffine(rgb, matrix, self.out_size, flags=flags, borderMode=cv2.BORDER_REPLICATE)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """uint16 depth at the output size, nearest neighbour."""
        columns = depth_axis(self.depth_size[0], self.out_size[0]).nearest(
            self.out_size[0], self.depth_size[0]
        )
        rows = depth_axis(self.depth_size[1], self.out_size[1]).nearest(self.out_size[1], self.depth_size[1])
        return depth[rows[:, None], columns[None, :]]

    def instances(self, image: np.ndarray) -> np.ndarray:
        """uint16 instance ids at the output size from a 2-D export at colour resolution (nearest)."""
        x, y = self._axes((image.shape[1], image.shape[0]))
        columns, rows = (
            x.nearest(self.out_size[0], image.shape[1]),
            y.nearest(self.out_size[1], image.shape[0]),
        )
        return image[rows[:, None], columns[None, :]].astype(np.uint16)

    def convert(self, frame: Frame, instances: np.ndarray | None) -> RecordedImages:
        """One frame's images at the output size; its colour and depth must have the first frame's sizes."""
        rgb, depth = frame.read_colour(), frame.read_depth()
        for part, image, size in (("colour", rgb, self.colour_size), ("depth", depth, self.depth_size)):
            if (image.shape[1], image.shape[0]) != size:
                raise SourceError(
                    frame.where(part),
                    f"is {image.shape[1]}x{image.shape[0]}, the scan's first frame {size[0]}x{size[1]}",
                )
        return RecordedImages(
            rgb=self.colour(rgb),
            depth=self.depth(depth),
            instances=None if instances is None else self.instances(instances),
        )
