"""``import_scannet``: ScanNet v2 scan folders -> one format-v1 dataset through the pipeline."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path

from ...build import BuildSummary, BuildUnit, SceneSource, SourceError, UnitResult, build_units
from ._annotation import read_label_map
from ._config import ScanNetConfig
from ._scan import ScanNetScan, open_scan, scan_id_of


def find_scans(root: Path, scan_ids: Sequence[str] | None = None) -> list[Path]:
    """The scan folders to import: ``root`` itself when it is a scan folder, else its sub-folders that
    are (sorted), restricted to ``scan_ids`` when given (each must exist)."""
    if not root.is_dir():
        raise SourceError(root, "not a folder")
    if scan_id_of(root) is not None:
        found = {root.name: root}
    else:
        found = {path.name: path for path in sorted(root.iterdir()) if path.is_dir() and scan_id_of(path)}
    if scan_ids:
        missing = [scan for scan in scan_ids if scan not in found]
        if missing:
            raise SourceError(root / missing[0], "no such scan folder (with a <scan id>_vh_clean_2.ply)")
        return [found[scan] for scan in scan_ids]
    if not found:
        raise SourceError(root, "holds no ScanNet scan folder (a folder with <scan id>_vh_clean_2.ply)")
    return list(found.values())


def open_scans(folders: Sequence[Path], *, frame_step: int = 1) -> list[ScanNetScan]:
    """Check every scan before anything is converted."""
    return [open_scan(folder, frame_step=frame_step) for folder in folders]


def import_scannet(
    scans: Sequence[ScanNetScan],
    out_dir: str | Path,
    config: ScanNetConfig,
    *,
    label_map: Path | None = None,
    overwrite: bool = False,
    workers: int = 1,
    progress: Callable[[UnitResult], None] | None = None,
) -> BuildSummary:
    """Convert checked scans (:func:`open_scans`) into a dataset at ``out_dir`` at the config's image size,
    categories through the label map TSV when given; each scan a unit of a resumable build
    (``build_units``: ``workers`` scans at once; a scan converted before with the same settings is kept)."""
    mapping = read_label_map(label_map) if label_map is not None else None
    units = [
        BuildUnit(scan.scan_id, functools.partial(scan_sources, scan, config, mapping)) for scan in scans
    ]
    names = ", ".join(scan.scan_id for scan in scans)
    return build_units(
        out_dir,
        units,
        config,
        license="ScanNet Terms of Use (the scans' licence applies to this dataset)",
        origin=f"ScanNet v2 scans {names}, imported by msgnav-replay, seed {config.seed}",
        overwrite=overwrite,
        workers=workers,
        progress=progress,
    )


def scan_sources(
    scan: ScanNetScan, config: ScanNetConfig, mapping: dict[str, str] | None
) -> list[SceneSource]:
    """The scan as the pipeline takes it, at the config's image size (a note when there is no label map)."""
    source = scan.scene_source((config.width, config.height), mapping, config.station_window)
    if mapping is None:
        note = "no label map (--label-map): categories are the raw annotation labels"
        source = dataclasses.replace(source, notes=(note, *source.notes))
    return [source]
