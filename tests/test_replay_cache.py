"""The replay cache: per-frame work reused in memory and on disk gives the same results as computing it,
its entries are written once and read back as they were, and ``cache stats|prune|clear`` manage it. The
pieces it relies on (the explored map's voxel set, the one-pass unique cells, the ground-truth matcher that
reworks only changed objects) equal the computations they replace."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.dataset import ObjectRecord
from msgnav_replay.eval import deterministic_table
from msgnav_replay.graph import (
    GraphObject,
    GroundTruthMatcher,
    LiftedDetection,
    LiftedFrame,
    SceneGraph,
    match_to_ground_truth,
)
from msgnav_replay.navigation import FrameContribution
from msgnav_replay.navigation._explored import VoxelSet, unique_rows
from msgnav_replay.perception import voxel_centres, voxel_keys
from msgnav_replay.perception._lifting import index_centres
from msgnav_replay.replay import ReplayCache, replay_cache_folder
from msgnav_replay.replay._replay_cache import CONTRIBUTION, INSTANCES, LIFTED

SMALL = ("--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2")
SMALL += ("--set", "graph.min_points=2")


def run(dataset: Path, out: Path, cache: Path, *extra: str) -> Path:
    args = ["eval", str(dataset), "--model", "local/oracle", "--out", str(out), "--cache-dir", str(cache)]
    result = CliRunner().invoke(main, [*args, "--quiet", *SMALL, *extra])
    assert result.exit_code == 0, result.output
    return out


def results_bytes(run_dir: Path) -> bytes:
    """results.parquet without its wall-clock column, as the bytes of its canonical JSON."""
    table = deterministic_table(pq.read_table(run_dir / "results.parquet"))
    return json.dumps(table.to_pylist(), sort_keys=True).encode()


def decisions_bytes(run_dir: Path) -> bytes:
    """decisions.jsonl with each line's wall-clock latency_s removed."""
    lines = (run_dir / "decisions.jsonl").read_text().splitlines()
    return "\n".join(
        json.dumps({k: v for k, v in json.loads(x).items() if k != "latency_s"}) for x in lines
    ).encode()


def replay_entries(cache: Path) -> int:
    store = ReplayCache(replay_cache_folder(cache))
    try:
        return store.stats().entries
    finally:
        store.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """The tiny dataset with local/oracle: reuse off; reuse on, both caches cold; then the replay cache warm
    with the replies asked again (--cache refresh), and everything warm."""
    root = tmp_path_factory.mktemp("reuse")
    dataset = write_tiny_dataset(root / "ds")
    runs = {"off": run(dataset, root / "off", root / "cache-off", "--set", "replay_cache=false")}
    runs["cold"] = run(dataset, root / "cold", root / "cache")
    runs["entries_after_cold"] = replay_entries(root / "cache")
    runs["replay_warm"] = run(dataset, root / "replay-warm", root / "cache", "--cache", "refresh")
    runs["entries_after_warm"] = replay_entries(root / "cache")
    runs["all_warm"] = run(dataset, root / "all-warm", root / "cache")
    runs["cache"] = root / "cache"
    runs["cache_off"] = root / "cache-off"
    return runs


def test_results_are_identical_with_and_without_reuse(runs):
    reference = runs["off"]
    assert len(pq.read_table(reference / "results.parquet")) == 3
    for name in ("cold", "replay_warm"):  # replies asked in all three: every column and field the same
        assert results_bytes(runs[name]) == results_bytes(reference), name
        assert decisions_bytes(runs[name]) == decisions_bytes(reference), name
    warm = pq.read_table(runs["all_warm"] / "results.parquet").to_pylist()
    assert sum(r["vlm_requests"] for r in warm) == 0 and sum(r["cache_hits"] for r in warm) > 0
    drop = ("vlm_requests", "cache_hits")
    same = [{k: v for k, v in r.items() if k not in (*drop, "wall_time_s")} for r in warm]
    cold = pq.read_table(reference / "results.parquet").to_pylist()
    assert same == [{k: v for k, v in r.items() if k not in (*drop, "wall_time_s")} for r in cold]


def test_the_replay_cache_is_written_once_and_read_back(runs):
    # 6 frames, each with its lifted detections, its explored-map part and (oracle) its visible instances;
    # AVU may add a vocabulary, and with it more lifted entries: at least 18.
    assert runs["entries_after_cold"] >= 18
    assert runs["entries_after_warm"] == runs["entries_after_cold"]  # every lookup was a hit
    assert replay_entries(runs["cache_off"]) == 0


def test_cache_stats_prune_and_clear_cover_the_replay_cache(runs, tmp_path):
    cache = tmp_path / "cache"
    for path in runs["cache"].rglob("*"):  # a copy: the module's runs keep theirs
        target = cache / path.relative_to(runs["cache"])
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file():
            target.write_bytes(path.read_bytes())
    entries = replay_entries(cache)
    shown = CliRunner().invoke(main, ["cache", "stats", "--cache-dir", str(cache), "--json"])
    assert json.loads(shown.output)["replay"]["entries"] == entries
    kept = CliRunner().invoke(
        main, ["cache", "prune", "--replay", "--older-than", "1", "--cache-dir", str(cache)]
    )
    assert kept.output.strip() == "removed 0 replay entries"  # all stored moments ago
    pruned = CliRunner().invoke(main, ["cache", "prune", "--replay", "--cache-dir", str(cache)])
    assert pruned.output.strip() == f"removed {entries} replay entries"
    assert replay_entries(cache) == 0


def test_replay_cache_prunes_by_the_time_an_entry_was_stored(tmp_path):
    store = ReplayCache(tmp_path / "replay")
    store.fetch("a", INSTANCES, lambda: frozenset({1}))
    assert store.prune(older_than_s=60.0) == 0
    assert store.prune(older_than_s=60.0, now=1e12) == 1  # far in the future, the entry is old
    store.close()


def test_codecs_give_back_what_was_stored(tmp_path):
    points = np.arange(12, dtype=np.float32).reshape(4, 3)
    lifted = LiftedFrame(
        detections=(
            LiftedDetection(points, "chair", 0.75, np.ones(4, np.float32) / 2, "kitchen", (1, 2, 5, 6)),
            LiftedDetection(points[:2], "table", 1.0, None, None, (0, 0, 3, 3)),
        ),
        bad_input=("empty mask",),
        filtered=("too few points after denoising",),
    )
    back = LIFTED.decode(LIFTED.encode(lifted))
    assert back.problem is None and back.bad_input == lifted.bad_input and back.filtered == lifted.filtered
    for got, want in zip(back.detections, lifted.detections, strict=True):
        assert (got.category, got.confidence, got.room, got.box) == (
            want.category,
            want.confidence,
            want.room,
            want.box,
        )
        assert np.array_equal(got.points, want.points) and got.points.dtype == np.float32
        assert (got.feature is None) == (want.feature is None)
    assert LIFTED.decode(LIFTED.encode(LiftedFrame(problem="frame without depth"))).problem == (
        "frame without depth"
    )
    part = FrameContribution(voxel_keys=np.array([3, 9], np.int64), free_cells=np.array([7], np.int64))
    got = CONTRIBUTION.decode(CONTRIBUTION.encode(part))
    assert got.skipped is None and got.voxel_keys.tolist() == [3, 9] and got.free_cells.tolist() == [7]
    assert got.occupied_cells.shape == (0,)
    assert INSTANCES.decode(INSTANCES.encode(None)) is None
    assert INSTANCES.decode(INSTANCES.encode(frozenset({2, 5}))) == frozenset({2, 5})


def test_memory_entries_are_read_only_and_computed_once(tmp_path):
    store = ReplayCache(None)
    calls = []

    def compute() -> FrameContribution:
        calls.append(1)
        return FrameContribution(voxel_keys=np.array([1, 2], np.int64))

    first = store.fetch("k", CONTRIBUTION, compute)
    assert store.fetch("k", CONTRIBUTION, compute) is first and len(calls) == 1
    with pytest.raises(ValueError):
        first.voxel_keys[0] = 5


def test_voxel_set_keeps_the_sorted_unique_keys_of_everything_added():
    rng = np.random.default_rng(3)
    voxels, added = VoxelSet(), []
    for _ in range(12):
        keys = np.unique(voxel_keys(rng.normal(size=(300, 3)) + rng.normal(size=3), 0.05))
        voxels.add(keys)
        added.append(keys)
        expected = voxel_centres(np.unique(np.concatenate(added)), 0.05)
        assert np.array_equal(index_centres(voxels.indices(), 0.05), expected)
    assert len(voxels) == len(np.unique(np.concatenate(added)))


def test_unique_rows_is_numpys_unique_over_rows():
    rng = np.random.default_rng(4)
    for size in (0, 1, 7, 500):
        cells = rng.integers(-20, 20, size=(size, 2))
        assert np.array_equal(unique_rows(cells), np.unique(cells, axis=0).reshape(-1, 2))


def test_ground_truth_matcher_reworks_only_changed_objects_and_agrees_with_the_function():
    def box(instance: int, low: float, high: float) -> ObjectRecord:
        return ObjectRecord(
            instance_id=instance,
            category="chair",
            room=None,
            center=np.full(3, (low + high) / 2),
            bbox_min=np.full(3, low),
            bbox_max=np.full(3, high),
        )

    scene = {1: box(1, 0.0, 1.0), 2: box(2, 5.0, 6.0)}
    graph = SceneGraph(vocabulary=["chair"])
    graph.objects[0] = GraphObject(object_id=0, category="chair", points=np.full((4, 3), 0.5, np.float32))
    matcher = GroundTruthMatcher(scene)
    assert matcher.match(graph) == match_to_ground_truth(graph, scene) == {0: 1}
    graph.objects[0].set_points(np.full((4, 3), 5.5, np.float32))  # moved into instance 2's box
    assert matcher.match(graph) == match_to_ground_truth(graph, scene) == {0: 2}
