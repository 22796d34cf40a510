"""Resumable builds (``build_units``): units give the files a serial build writes, a build run again keeps
the units it converted (finished or stopped by an error), other settings convert them again, and two
worker processes write the same files as one."""

from __future__ import annotations

import functools
import json
import pickle
from pathlib import Path

import pytest

from msgnav_replay.dataset import LFSPointerError, validate_dataset
from msgnav_replay.dataset.build import BuildUnit, SourceError, build_dataset, build_units
from msgnav_replay.dataset.build._units import BUILD_DIR
from msgnav_replay.dataset.sources.synth import SynthConfig
from msgnav_replay.dataset.sources.synth._synthesize import synthetic_scene

CONFIG = SynthConfig(
    scenes=2, episodes_per_scene=1, width=32, height=32, station_spacing=1.5, subtasks_min=2, subtasks_max=2,
    surface_samples=32, views_per_station=3,
)  # fmt: skip
OPTIONS = {"license": "CC0-1.0", "origin": "test"}


def synthetic_sources(scene_index: int, config: SynthConfig, fail: bool = False) -> list:
    if fail:
        raise SourceError(f"scene{scene_index}.glb", "broken on purpose")
    return [synthetic_scene(scene_index, config)]


def units(config: SynthConfig = CONFIG, failing: int | None = None) -> list[BuildUnit]:
    return [
        BuildUnit(f"s{k}", functools.partial(synthetic_sources, k, config, k == failing))
        for k in range(config.scenes)
    ]


def dataset_files(root: Path) -> dict[str, bytes]:
    """Every file of the dataset but the build's records."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and BUILD_DIR not in p.relative_to(root).parts
    }


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("units") / "dataset"
    done = []
    summary = build_units(out, units(), CONFIG, **OPTIONS, progress=lambda r: done.append((r.name, r.kept)))
    assert summary.kept == () and set(summary.peak_memory_mb) == {"s0", "s1"}
    return out, done


def test_units_write_the_files_of_a_serial_build(built, tmp_path):
    out, done = built
    assert done == [("s0", False), ("s1", False)]
    serial = build_dataset(
        tmp_path / "serial", (synthetic_scene(k, CONFIG) for k in range(CONFIG.scenes)), CONFIG, **OPTIONS
    )
    assert dataset_files(out) == dataset_files(serial.path)
    assert validate_dataset(out, quick=True).ok
    assert sorted(p.name for p in (out / BUILD_DIR).iterdir()) == ["s0.json", "s1.json"]


def test_a_build_run_again_keeps_its_units_and_merges_their_summary(built, tmp_path):
    out, _ = built
    scene_files = {p: p.stat().st_mtime_ns for p in (out / "scenes").rglob("*") if p.is_file()}
    files = dataset_files(out)
    summary = build_units(out, units(), CONFIG, **OPTIONS)
    assert summary.kept == ("s0", "s1") and summary.peak_memory_mb == {}
    assert [s.scene_id for s in summary.scenes] == json.loads((out / "dataset.json").read_text())["scenes"]
    assert dataset_files(out) == files
    assert all(p.stat().st_mtime_ns == mtime for p, mtime in scene_files.items())  # not written again


def test_a_unit_whose_file_changed_is_converted_again(built, tmp_path):
    out, _ = built
    files = dataset_files(out)
    frame = sorted((out / "scenes" / "s0").rglob("*.jpg"))[0]
    frame.write_bytes(b"truncated")  # no longer the size its unit recorded
    summary = build_units(out, units(), CONFIG, **OPTIONS)
    assert summary.kept == ("s1",) and list(summary.peak_memory_mb) == ["s0"]
    assert dataset_files(out) == files


def test_an_error_keeps_the_units_done_for_the_next_run(tmp_path):
    out = tmp_path / "dataset"
    with pytest.raises(SourceError, match="broken on purpose"):
        build_units(out, units(failing=1), CONFIG, **OPTIONS)
    partial = tmp_path / ".dataset.partial"
    assert not out.exists() and (partial / BUILD_DIR / "s0.json").is_file()
    summary = build_units(out, units(), CONFIG, **OPTIONS)
    assert summary.kept == ("s0",) and list(summary.peak_memory_mb) == ["s1"]
    assert not partial.exists() and validate_dataset(out, quick=True).ok


def test_an_error_before_any_unit_is_done_leaves_nothing(tmp_path):
    out = tmp_path / "dataset"
    with pytest.raises(SourceError):
        build_units(out, units(failing=0), CONFIG, **OPTIONS)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_other_settings_convert_every_unit_again_and_need_overwrite(built, tmp_path):
    out = tmp_path / "dataset"
    build_units(out, units(), CONFIG, **OPTIONS)
    other = SynthConfig(**{**CONFIG.__dict__, "jpeg_quality": 60})
    with pytest.raises(FileExistsError):
        build_units(out, units(other), other, **OPTIONS)
    summary = build_units(out, units(other), other, **OPTIONS, overwrite=True)
    assert summary.kept == ()


def test_two_worker_processes_write_the_files_of_one(built, tmp_path):
    out, _ = built
    frames = []
    parallel = build_units(
        tmp_path / "parallel", units(), CONFIG, **OPTIONS, workers=2, frame_events=lambda *e: frames.append(e)
    )
    assert set(parallel.peak_memory_mb) == {"s0", "s1"}
    assert dataset_files(parallel.path) == dataset_files(out)
    assert {(unit, scene) for unit, scene, _, _ in frames} == {("s0", "s0"), ("s1", "s1")}


def test_errors_of_a_worker_process_reach_the_driver_whole():
    # A unit's error is pickled in its worker and raised again in the driver: same class, file, field, line.
    for error in (
        SourceError("scan/scene.ply", "truncated", field="vertex"),
        LFSPointerError("scan/scene.sens", 1234),
    ):
        again = pickle.loads(pickle.dumps(error))
        assert type(again) is type(error) and again.describe() == error.describe() == str(again)
        assert (again.file, again.field) == (error.file, error.field)
