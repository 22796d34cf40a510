"""Speed and memory of M3DSG construction (paper 3.2): perception + lifting + association + edges per frame.

A full replay (every frame of a scene in id order, ``gt`` plugin) is timed at
the sample dataset's resolution and at 640x480, with frames decoded
beforehand (decoding is dataset I/O, reported separately). The same figure is
measured in the same run for a literal reference: association by per-point
nearest neighbour against every object (no bounding-box pre-check, no
KD-tree), as a straightforward implementation would do. The reference is slow,
so both are timed on the same first ``--reference-frames`` frames for the
ratio. Memory: traced allocations of the graph at quarters of the replay,
against frames and objects, show that it grows with objects, not frames. The process's allocator keeps
freed memory as a replay worker's does (``processes.keep_freed_memory``); ``--default-allocator`` leaves
glibc's defaults, for the difference.

Usage: python benchmarks/graph_build.py [--dataset datasets/sample] [--dataset-640 DIR] [--default-allocator]
Without ``--dataset-640`` a one-scene 640x480 dataset is synthesised into a temporary folder first.
The last line is ``RESULT fps_640=<f> ref_fps_640=<f> ratio=<f>``.
"""

from __future__ import annotations

import argparse
import gc
import os
import tempfile
import time
import tracemalloc
from pathlib import Path

from msgnav_replay.config import MSGNavConfig
from msgnav_replay.dataset import Dataset
from msgnav_replay.graph import GraphBuilder
from msgnav_replay.perception import initial_vocabulary, load_perception
from msgnav_replay.processes import keep_freed_memory


def load_frames(dataset_dir: str | Path):
    dataset = Dataset(dataset_dir)
    scene = dataset.scene(dataset.info.scenes[0])
    start = time.perf_counter()
    frames = [scene.load_frame(scene.frames[i]) for i in sorted(scene.frames)]
    return scene, frames, len(frames) / (time.perf_counter() - start)


def replay(
    scene, frames, *, reference: bool = False, checkpoints: tuple[int, ...] = ()
) -> tuple[float, list]:
    """Frames per second of a replay; at each checkpoint (frames done) the traced memory if tracing."""
    config = MSGNavConfig()
    builder = GraphBuilder(
        config.graph,
        load_perception("gt", config.perception, scene),
        initial_vocabulary(),
        reference_overlap=reference,
    )
    memory = []
    gc.collect()
    start = time.perf_counter()
    for count, frame in enumerate(frames, start=1):
        builder.add_frame(frame)
        if count in checkpoints:
            memory.append((count, len(builder.graph.objects), tracemalloc.get_traced_memory()[0]))
    return len(frames) / (time.perf_counter() - start), memory


def measure(label: str, dataset_dir: str | Path, reference_frames: int) -> tuple[float, float, float]:
    scene, frames, load_fps = load_frames(dataset_dir)
    height, width = frames[0].rgb.shape[:2]
    fps, _ = replay(scene, frames)
    prefix = frames[:reference_frames]
    prefix_fps, _ = replay(scene, prefix)
    ref_fps, _ = replay(scene, prefix, reference=True)
    print(
        f"{label}: {width}x{height}, {len(frames)} frames: {fps:.1f} frames/s (full replay); first "
        f"{len(prefix)} frames: {prefix_fps:.1f} vs reference {ref_fps:.2f} frames/s "
        f"(x{prefix_fps / ref_fps:.1f}); decoding alone {load_fps:.1f} frames/s",
        flush=True,
    )
    quarters = tuple(sorted({max(1, len(frames) * k // 4) for k in (1, 2, 3, 4)}))
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    _, memory = replay(scene, frames, checkpoints=quarters)
    tracemalloc.stop()
    for count, objects, traced in memory:
        graph_bytes = traced - base
        print(
            f"  memory after {count:5d} frames: {objects:4d} objects, graph {graph_bytes / 2**20:7.2f} MiB, "
            f"{graph_bytes / max(objects, 1) / 1024:6.1f} KiB/object, "
            f"{graph_bytes / count / 1024:6.1f} KiB/frame"
        )
    return fps, ref_fps, prefix_fps / ref_fps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(Path(__file__).resolve().parents[1] / "datasets" / "sample"))
    parser.add_argument("--dataset-640", default=None, help="a 640x480 dataset (default: synthesise one)")
    parser.add_argument("--reference-frames", type=int, default=40)
    parser.add_argument("--default-allocator", action="store_true", help="leave glibc's malloc settings")
    args = parser.parse_args()
    kept = False if args.default_allocator else keep_freed_memory()
    print(f"allocator keeps freed memory (as a replay worker's): {kept}")

    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    measure("sample", args.dataset, args.reference_frames)
    with tempfile.TemporaryDirectory() as scratch:
        dataset_640 = args.dataset_640
        if dataset_640 is None:
            from msgnav_replay.dataset.sources.synth import SynthConfig, synthesize

            dataset_640 = Path(scratch) / "synth640"
            print("synthesising a 640x480 scene (takes minutes) ...", flush=True)
            synthesize(
                dataset_640, SynthConfig(scenes=1, episodes_per_scene=1, seed=1, width=640, height=480)
            )
        fps_640, ref_fps_640, ratio = measure("640x480", dataset_640, args.reference_frames)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"RESULT fps_640={fps_640:.1f} ref_fps_640={ref_fps_640:.2f} ratio={ratio:.1f}")


if __name__ == "__main__":
    main()
