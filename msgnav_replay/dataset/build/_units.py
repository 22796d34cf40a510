"""Resumable builds, in parallel: a dataset made of units (a ScanNet scan, an HM3D scene and its storeys),
each converted on its own, in a process of its own when there are several workers (or as a task on a Ray
cluster, ``_ray_units``).

The build writes into ``.<OUT>.partial`` beside OUT. A unit builds its scenes (:func:`build_scene`) into a
folder of its own there, moves them into place and then records its completion in
``.build/<unit>.json``: the settings' key, its episode lines, its scenes' summaries and the size of every
file it wrote. When every unit is done, ``episodes.jsonl`` and ``dataset.json`` are written from the
records in unit order (the files are those a serial build writes) and the folder becomes OUT.

Run again with the same settings, a unit whose record has the same key and whose files are all there,
with their sizes, is kept: a build stopped halfway (in ``.<OUT>.partial``) or finished (in OUT itself,
which keeps ``.build/``) converts only the rest, and its summary merges the kept scenes'. Other settings
make every unit convert again, in OUT only with ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import queue
import resource
import shutil
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing.context import BaseContext
from pathlib import Path
from typing import Literal

from .. import _schema as schema
from ._config import BuildConfig
from ._pipeline import BuildSummary, SceneSummary, build_scene
from ._source import SceneSource
from ._writer import check_destination, write_json, write_jsonl

BUILD_DIR = ".build"
"""Where a dataset folder (or its partial build) keeps each unit's completion record."""


@dataclass(frozen=True)
class BuildUnit:
    """One piece of a build converted on its own."""

    name: str
    """Unique among the build's units; its record is ``.build/<name>.json``."""
    make_sources: Callable[[], Iterable[SceneSource]]
    """Reads the unit's input and yields its scenes; picklable (a module function or a partial of one)
    when units run in worker processes."""


@dataclass(frozen=True)
class UnitResult:
    """A unit converted now or kept from before."""

    name: str
    lines: list[dict]
    """Its episode lines, in order."""
    scenes: tuple[SceneSummary, ...]
    files: dict[str, int]
    """{path in the dataset folder: size} of every file it wrote."""
    kept: bool = False
    """Converted by an earlier run and kept."""
    peak_memory_mb: float | None = None
    """Peak resident memory of the process that converted it (MB); None when kept."""


FrameEvents = Callable[[str, str, int, int], None]
"""(unit, scene id, frames written, frames in all) as a scene's rendered views are written."""


def settings_key(config: BuildConfig, license: str, origin: str) -> str:
    """sha256 of everything a unit's files depend on besides its input: the settings, licence and origin."""
    settings = {"config": dataclasses.asdict(config), "license": license, "origin": origin}
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()


def _written_files(folder: Path, names: Iterable[str]) -> dict[str, int]:
    """{path relative to ``folder``: size} of every file below the entries ``names`` of ``folder``."""
    files = {}
    for name in names:
        entry = folder / name
        paths = [entry] if entry.is_file() else sorted(p for p in entry.rglob("*") if p.is_file())
        files.update({p.relative_to(folder).as_posix(): p.stat().st_size for p in paths})
    return files


def kept_unit(work: Path, name: str, key: str) -> UnitResult | None:
    """The unit's earlier result when its record has ``key`` and every file it lists is there with its
    size; else None."""
    record_path = work / BUILD_DIR / f"{name}.json"
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError):
        return None
    if record.get("key") != key:
        return None
    for relative, size in record["files"].items():
        path = work / relative
        if not path.is_file() or path.stat().st_size != size:
            return None
    scenes = tuple(SceneSummary(**{**s, "notes": tuple(s["notes"])}) for s in record["scenes"])
    return UnitResult(name, record["lines"], scenes, record["files"], kept=True)


def convert_unit(unit: BuildUnit, work: Path, config: BuildConfig, key: str, events: FrameEvents | None):
    """Build the unit's scenes into ``work/.build/<name>.tmp``, move them into ``work`` and record the unit
    as done (the record written last, by rename)."""
    build = work / BUILD_DIR
    staging = build / f"{unit.name}.tmp"
    shutil.rmtree(staging, ignore_errors=True)
    (staging / schema.SCENES_DIR).mkdir(parents=True)
    lines, scenes = [], []
    for source in unit.make_sources():
        views = None
        if events is not None:
            views = _SceneEvents(events, unit.name, source.scene_id)
        scene_lines, summary = build_scene(staging, source, config, views)
        lines += scene_lines
        scenes.append(summary)
    entries = [f"{schema.SCENES_DIR}/{s.scene_id}" for s in scenes]
    if (staging / schema.GOALS_DIR).is_dir():
        entries += [f"{schema.GOALS_DIR}/{p.name}" for p in sorted((staging / schema.GOALS_DIR).iterdir())]
    files = _written_files(staging, entries)
    for entry in entries:
        target = work / entry
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.is_dir():
            shutil.rmtree(target)
        (staging / entry).replace(target)
    record = {
        "key": key,
        "lines": lines,
        "scenes": [dataclasses.asdict(s) for s in scenes],
        "files": files,
    }
    partial = build / f"{unit.name}.json.partial"
    partial.write_text(json.dumps(record) + "\n")  # key order kept: the lines are written back as they are
    partial.replace(build / f"{unit.name}.json")
    shutil.rmtree(staging)
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return UnitResult(unit.name, lines, tuple(scenes), files, peak_memory_mb=peak_kib / 1024)


@dataclass(frozen=True)
class _SceneEvents:
    """A scene's frame progress, as the pipeline reports it, tagged with its unit and scene (picklable)."""

    events: FrameEvents
    unit: str
    scene_id: str

    def __call__(self, done: int, total: int) -> None:
        self.events(self.unit, self.scene_id, done, total)


@dataclass(frozen=True)
class _QueueEvents:
    """Frame events of a worker process, put on the driver's queue."""

    events: queue.Queue

    def __call__(self, unit: str, scene_id: str, done: int, total: int) -> None:
        self.events.put((unit, scene_id, done, total))


def _work_folder(out: Path, key: str, *, overwrite: bool) -> tuple[Path, bool]:
    """Where the build writes, ``.<OUT>.partial`` beside OUT, and whether it is OUT's dataset moved there:
    a finished dataset in OUT built with ``key`` is moved there to be added to; else the folder holds
    what an interrupted build left (its units are kept if their key is ``key``), or nothing."""
    work = out.parent / f".{out.name}.partial"
    finished = (out / BUILD_DIR).is_dir() and any(
        kept_unit(out, p.stem, key) is not None for p in (out / BUILD_DIR).glob("*.json")
    )
    if finished and not overwrite:
        shutil.rmtree(work, ignore_errors=True)
        out.rename(work)
        return work, True
    check_destination(out, overwrite=overwrite)
    work.mkdir(parents=True, exist_ok=True)
    return work, False


def build_units(
    out_dir: str | Path,
    units: Sequence[BuildUnit],
    config: BuildConfig,
    *,
    license: str,
    origin: str,
    overwrite: bool = False,
    workers: int | None = 1,
    progress: Callable[[UnitResult], None] | None = None,
    frame_events: FrameEvents | None = None,
    executor: Literal["local", "ray"] = "local",
    ray_address: str | None = None,
) -> BuildSummary:
    """Build ``units`` into a format-v1 dataset at ``out_dir`` (see the module docstring), ``workers``
    units at a time (in processes of their own when more than 1; with ``executor="ray"`` as tasks on the
    Ray cluster at ``ray_address``, ``_ray_units``, None workers: its CPUs), keeping those converted before.

    Args:
        progress: told each unit's result as it is done (kept ones first).
        frame_events: told (unit, scene id, frames written, frames in all) as rendered views are written.

    On an error the units done stay in ``.<OUT>.partial`` (a partial build with none is removed) and OUT
    is left as it was."""
    out = Path(out_dir)
    key = settings_key(config, license, origin)
    work, was_out = _work_folder(out, key, overwrite=overwrite)
    results: dict[str, UnitResult] = {}
    try:
        (work / BUILD_DIR).mkdir(exist_ok=True)
        pending = []
        for unit in units:
            kept = kept_unit(work, unit.name, key)
            if kept is None:
                pending.append(unit)
                continue
            results[unit.name] = kept
            if progress is not None:
                progress(kept)
        if executor == "ray":
            from ._ray_units import convert_on_ray

            convert_on_ray(pending, work, config, key, workers, results, progress, frame_events, ray_address)
        elif workers is None or workers <= 1 or len(pending) <= 1:
            for unit in pending:
                results[unit.name] = convert_unit(unit, work, config, key, frame_events)
                if progress is not None:
                    progress(results[unit.name])
        else:
            _convert_in_processes(pending, work, config, key, workers, results, progress, frame_events)
    except BaseException:
        if was_out:
            os.replace(work, out)  # the dataset as it was, with the units done now beside its own
        elif not results:
            shutil.rmtree(work, ignore_errors=True)
        raise
    ordered = [results[unit.name] for unit in units]
    _finish(work, out, ordered, config, license, origin)
    return BuildSummary(
        out,
        tuple(s for r in ordered for s in r.scenes),
        kept=tuple(r.name for r in ordered if r.kept),
        peak_memory_mb={r.name: r.peak_memory_mb for r in ordered if r.peak_memory_mb is not None},
    )


def _convert_in_processes(
    pending: Sequence[BuildUnit],
    work: Path,
    config: BuildConfig,
    key: str,
    workers: int,
    results: dict[str, UnitResult],
    progress: Callable[[UnitResult], None] | None,
    frame_events: FrameEvents | None,
) -> None:
    """Each pending unit in a fresh worker process (so that its peak memory is its own), ``workers`` at
    once; frame events come back through a queue that a thread of the driver hands to ``frame_events``."""
    from ...processes import build_worker_context

    context = build_worker_context()
    with context.Manager() as manager:
        events_queue = manager.Queue()
        relay = threading.Thread(target=_relay, args=(events_queue, frame_events), daemon=True)
        relay.start()
        try:
            _run_pool(pending, work, config, key, workers, results, progress, context, events_queue)
        finally:
            events_queue.put(None)
            relay.join()


def _run_pool(
    pending: Sequence[BuildUnit],
    work: Path,
    config: BuildConfig,
    key: str,
    workers: int,
    results: dict[str, UnitResult],
    progress: Callable[[UnitResult], None] | None,
    context: BaseContext,
    events_queue: queue.Queue,
) -> None:
    """The units in a pool of ``workers`` processes, one fresh process each; the first error stops the
    rest (those running finish, those waiting are cancelled) and is raised."""
    events = _QueueEvents(events_queue)
    with ProcessPoolExecutor(workers, mp_context=context, max_tasks_per_child=1) as pool:
        futures: dict[Future, BuildUnit] = {
            pool.submit(convert_unit, unit, work, config, key, events): unit for unit in pending
        }
        remaining = set(futures)
        while remaining:
            done, remaining = wait(remaining, return_when=FIRST_EXCEPTION)
            for future in sorted(done, key=lambda f: pending.index(futures[f])):
                error = future.exception()
                if error is not None:
                    for other in remaining:
                        other.cancel()
                    raise error
                result = future.result()
                results[result.name] = result
                if progress is not None:
                    progress(result)


def _relay(events_queue: queue.Queue, frame_events: FrameEvents | None) -> None:
    """Hand the workers' frame events to ``frame_events`` until a None comes."""
    while (event := events_queue.get()) is not None:
        if frame_events is not None:
            frame_events(*event)


def _finish(
    work: Path, out: Path, results: Sequence[UnitResult], config: BuildConfig, license: str, origin: str
) -> None:
    """Remove what no unit of this build wrote (scenes of units built before and left out now), write
    episodes.jsonl and dataset.json from the units' results and move the folder to ``out`` (replacing the
    dataset there: ``overwrite`` was checked when the build began)."""
    wanted = {relative for r in results for relative in r.files}
    for top in (schema.SCENES_DIR, schema.GOALS_DIR):
        for path in sorted((work / top).rglob("*"), reverse=True) if (work / top).is_dir() else []:
            if path.is_file() and path.relative_to(work).as_posix() not in wanted:
                path.unlink()
            elif path.is_dir() and not any(path.iterdir()):
                path.rmdir()
    names = {f"{r.name}.json" for r in results}
    for entry in (work / BUILD_DIR).iterdir():
        if entry.name in names:
            continue
        if entry.is_dir():  # a stopped unit's staging
            shutil.rmtree(entry)
        else:  # the record of a unit left out now
            entry.unlink()
    (work / schema.GOALS_DIR).mkdir(exist_ok=True)
    write_jsonl(work / schema.EPISODES_JSONL, [line for r in results for line in r.lines])
    write_json(
        work / schema.DATASET_JSON,
        {
            "format": schema.FORMAT_NAME,
            "version": schema.FORMAT_VERSION,
            "name": config.name,
            "success_distance": config.success_distance,
            "scenes": [s.scene_id for r in results for s in r.scenes],
            "camera_height": config.camera_height,
            "license": license,
            "source": origin,
        },
    )
    if out.exists():
        shutil.rmtree(out)
    os.replace(work, out)
