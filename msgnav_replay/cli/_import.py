"""``msgnav-replay datasets import SOURCE ...``: convert recorded scenes of another layout into format v1.

Every importer prints the build summary, or, for bad or partial input, one line naming the file and what
is wrong, and exits 2 with nothing left in OUT (the scans or scenes converted before the error stay in
``.OUT.partial`` beside it, kept by the next run).
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import click

from ..dataset import DatasetError, files_under, reject_lfs_pointers
from ..dataset.build import BuildError
from ..dataset.sources.hm3d import GoatHM3DConfig
from ..dataset.sources.scannet import ScanNetConfig
from ._build_options import BuildBar, build_options, echo_summary, parse_size
from ._options import RAY_ADDRESS_OPTION

EXIT_BAD_INPUT = 2
WORKERS_HELP = (
    "How many {0} are converted at once, each in a process of its own. Run again with the same settings, "
    "the command keeps the {0} it converted before (in OUT, or in the .OUT.partial folder a stopped run "
    "left beside it)."
)


@contextmanager
def one_line_errors(*sources: Path) -> Iterator[None]:
    """Any error of the block as one line on stderr and exit 2: bad input (the file and what is wrong), a
    non-empty OUT, a scene that cannot become a dataset, or anything unforeseen in the input."""
    try:
        yield
    except DatasetError as error:
        message = error.describe()
    except (FileExistsError, BuildError) as error:
        message = str(error)
    except Exception as error:  # odd input must still end in one line, not a traceback
        named = " and ".join(str(source) for source in sources)
        message = f"{named}: import failed unexpectedly ({type(error).__name__}: {error})"
    else:
        return
    click.echo(message, err=True)
    sys.exit(EXIT_BAD_INPUT)


@click.group("import")
def import_group() -> None:
    """Convert recorded scenes (ScanNet scans, HM3D scenes with GOAT-Bench episodes) into a replay dataset
    (format v1)."""


def _scan_ids(_ctx: click.Context, _param: click.Parameter, value: str | None) -> list[str] | None:
    return [scan.strip() for scan in value.split(",") if scan.strip()] if value else None


@import_group.command("scannet")
@click.argument("scans", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--scans", "scan_ids", default=None, callback=_scan_ids, help="Comma-separated scan ids (default all)."
)
@build_options(
    ScanNetConfig,
    station_spacing_help="A new station starts when the camera is this far from its first frame (m).",
)
@click.option(
    "--station-window",
    default=ScanNetConfig.station_window,
    show_default=True,
    help="A new station also starts this many frame numbers after the station's first frame.",
)
@click.option(
    "--frame-step",
    default=ScanNetConfig.frame_step,
    show_default=True,
    type=click.IntRange(min=1),
    help="Import the frames whose number is a multiple of this (10 keeps about 3 a second).",
)
@click.option(
    "--size",
    default=None,
    callback=parse_size,
    help="Output image size WIDTHxHEIGHT (default: the depth images' size).",
)
@click.option(
    "--label-map",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="scannetv2-labels.combined.tsv: categories from its 'category' column (ScanNet-200 names).",
)
@click.option(
    "--goal-images",
    type=click.Choice(["crop", "render"]),
    default=ScanNetConfig.recorded_goal_images,
    show_default=True,
    help="Image goals cropped from the frame showing the target best, or rendered from the mesh.",
)
@click.option(
    "--success-distance",
    default=ScanNetConfig.success_distance,
    show_default=True,
    help="Success threshold to the nearest goal viewpoint (m).",
)
@click.option("--overwrite", is_flag=True, help="Replace a dataset already in OUT.")
@click.option(
    "--workers", default=1, show_default=True, type=click.IntRange(min=1), help=WORKERS_HELP.format("scans")
)
def scannet(
    scans: Path,
    out: Path,
    scan_ids: list[str] | None,
    settings: dict,
    station_window: float,
    frame_step: int,
    size: tuple[int, int] | None,
    label_map: Path | None,
    goal_images: str,
    success_distance: float,
    overwrite: bool,
    workers: int,
) -> None:
    """Import ScanNet v2 scans: SCANS is a scan folder (sceneXXXX_YY/ with its .sens or its SensReader
    export, mesh, segs.json and aggregation.json) or a folder of them; OUT the dataset folder to write.

    Frames with invalid poses are skipped and counted; stations are grouped from the recorded trajectory,
    which each subtask's route replays; the nav map comes from the mesh."""
    with one_line_errors(scans):
        folders = [scans / scan for scan in scan_ids if (scans / scan).is_dir()] if scan_ids else [scans]
        extra = [label_map] if label_map is not None else []
        reject_lfs_pointers([*(path for folder in folders for path in files_under(folder)), *extra])
    from ..dataset.sources.scannet import find_scans, import_scannet, open_scans

    with one_line_errors(scans):
        opened = open_scans(find_scans(scans, scan_ids), frame_step=frame_step)
    width, height = size or opened[0].depth_size
    try:
        config = ScanNetConfig(
            width=width,
            height=height,
            station_window=station_window,
            frame_step=frame_step,
            recorded_goal_images=goal_images,
            success_distance=success_distance,
            **settings,
        )
    except ValueError as error:
        raise click.BadParameter(str(error)) from None
    bar = BuildBar(len(opened))
    try:
        with one_line_errors(scans):
            summary = import_scannet(
                opened,
                out,
                config,
                label_map=label_map,
                overwrite=overwrite,
                workers=workers,
                progress=bar.progress,
            )
    finally:
        bar.close()
    echo_summary(summary)


@import_group.command("goat-hm3d")
@click.option(
    "--scenes",
    "scenes_root",
    required=True,
    type=click.Path(path_type=Path),
    help="HM3D scenes folder (data/scene_datasets, or hm3d/ or hm3d/val/ below it): <n>-<hash>/ folders with "
    "<hash>.glb (the glb download's plain textures), <hash>.semantic.glb and <hash>.semantic.txt.",
)
@click.option(
    "--episodes",
    "goat_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="GOAT-Bench episodes folder holding <split>/content/<hash>.json.gz "
    "(data/datasets/goat_bench/hm3d/v1, or the split's folder).",
)
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--split", default=GoatHM3DConfig.split, show_default=True, help="GOAT-Bench split to import.")
@click.option(
    "--scenes-only",
    "scene_ids",
    default=None,
    callback=_scan_ids,
    help="Comma-separated scenes to import, by hash or folder name (TEEsavR23oF, 00800-TEEsavR23oF).",
)
@build_options(
    GoatHM3DConfig,
    station_spacing_help="Spacing of the station grid over the navigable floor (m).",
    planned_episodes=False,
)
@click.option(
    "--size",
    default=f"{GoatHM3DConfig.width}x{GoatHM3DConfig.height}",
    show_default=True,
    callback=parse_size,
    help="Image size WIDTHxHEIGHT of the station views.",
)
@click.option(
    "--hfov",
    "hfov_deg",
    default=GoatHM3DConfig.hfov_deg,
    show_default=True,
    help="Views' field of view (deg).",
)
@click.option(
    "--pitch",
    "pitch_deg",
    default=GoatHM3DConfig.pitch_deg,
    show_default=True,
    help="Views' tilt, negative looks down (deg; MSGNav's paper gives none, 3D-Mem's tilt is -30).",
)
@click.option(
    "--views-per-station",
    default=GoatHM3DConfig.views_per_station,
    show_default=True,
    help="Views per station (MSGNav: 7).",
)
@click.option(
    "--view-step",
    "view_step_deg",
    default=GoatHM3DConfig.view_step_deg,
    show_default=True,
    help="Yaw between a station's views (deg; MSGNav: 40).",
)
@click.option(
    "--camera-height",
    default=GoatHM3DConfig.camera_height,
    show_default=True,
    help="Camera height above the floor (m; GOAT-Bench: 1.31 on a 1.41 m agent).",
)
@click.option(
    "--success-distance",
    default=GoatHM3DConfig.success_distance,
    show_default=True,
    help="Success threshold to the nearest goal view point (m; GOAT-Bench: 0.25).",
)
@click.option(
    "--texture-filter",
    type=click.Choice(["bilinear", "nearest"]),
    default=GoatHM3DConfig.texture_filter,
    show_default=True,
    help="How the render mesh's textures are sampled.",
)
@click.option("--overwrite", is_flag=True, help="Replace a dataset already in OUT.")
@click.option(
    "--workers",
    default=None,
    type=click.IntRange(min=1),
    help=WORKERS_HELP.format("scenes") + " Default 1; with --executor ray the cluster's CPUs.",
)
@click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="local: processes of this machine; ray: Ray tasks on a cluster whose nodes all see the inputs and "
    "OUT at the same paths (pip install -e '.[ray]').",
)
@RAY_ADDRESS_OPTION
def goat_hm3d(
    scenes_root: Path,
    goat_dir: Path,
    out: Path,
    split: str,
    scene_ids: list[str] | None,
    settings: dict,
    size: tuple[int, int],
    hfov_deg: float,
    pitch_deg: float,
    views_per_station: int,
    view_step_deg: float,
    camera_height: float,
    success_distance: float,
    texture_filter: str,
    overwrite: bool,
    workers: int | None,
    executor: str,
    ray_address: str | None,
) -> None:
    """Import GOAT-Bench episodes on HM3D scenes into OUT, the dataset folder to write.

    Each scene is rendered offline from its textured mesh at stations on a grid over the navigable floor
    (and at every episode's start); GOAT's subtasks keep their order, targets and view points, and image
    goals are rendered from their own cameras. One dataset scene per storey that episodes start on."""
    from ..dataset.sources.hm3d._files import reject_input_pointers, scene_hash

    if executor == "ray" and importlib.util.find_spec("ray") is None:
        click.echo("--executor ray needs Ray, which is not installed: pip install -e '.[ray]'", err=True)
        sys.exit(EXIT_BAD_INPUT)
    with one_line_errors(scenes_root, goat_dir):
        hashes = {scene_hash(scene).rpartition("-")[2] for scene in scene_ids} if scene_ids else None
        reject_input_pointers(scenes_root, goat_dir, split, hashes)
    from ..dataset.sources.hm3d import import_goat_hm3d, open_goat_hm3d

    try:
        config = GoatHM3DConfig(
            width=size[0],
            height=size[1],
            split=split,
            hfov_deg=hfov_deg,
            pitch_deg=pitch_deg,
            views_per_station=views_per_station,
            view_step_deg=view_step_deg,
            camera_height=camera_height,
            success_distance=success_distance,
            texture_filter=texture_filter,
            **settings,
        )
    except ValueError as error:
        raise click.BadParameter(str(error)) from None
    with one_line_errors(scenes_root, goat_dir):
        opened = open_goat_hm3d(scenes_root, goat_dir, split, scene_ids)
    bar = BuildBar(len(opened))
    try:
        with one_line_errors(scenes_root, goat_dir):
            summary = import_goat_hm3d(
                opened,
                out,
                config,
                overwrite=overwrite,
                workers=workers if executor == "ray" else workers or 1,
                progress=bar.progress,
                frame_events=bar.frame_events,
                executor=executor,
                ray_address=ray_address,
            )
    finally:
        bar.close()
    echo_summary(summary)
