"""Cost of the checks ``eval`` runs before its first episode, on a dataset (default the sample).

``Dataset.check_files_exist`` (the tables and nav maps read) and ``check_replay_images`` (every frame and
goal image the episodes can read, by its header and chunk structure, as ``datasets validate --quick``) are
timed on a freshly opened dataset, as ``eval`` meets them, and compared in the same run with
``validate_dataset(quick=True)``, which checks the whole dataset.

Usage: python benchmarks/eval_checks.py [DATASET] [--repeats N]
The last line is ``RESULT check_s=<f> files=<n> validate_quick_s=<f> ratio=<f>`` (ratio: validate / check;
the times are the best of N).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from msgnav_replay.dataset import Dataset, check_replay_images, validate_dataset


def timed_check(root: Path) -> float:
    started = time.perf_counter()
    dataset = Dataset(root)
    dataset.check_files_exist(dataset.episodes)
    check_replay_images(dataset, dataset.episodes)
    return time.perf_counter() - started


def image_files(root: Path) -> int:
    dataset = Dataset(root)
    frames = [dataset.scene(s).frames for s in dict.fromkeys(e.scene for e in dataset.episodes)]
    per_frame = sum(
        1 + (r.depth_scale > 0) + bool(r.instances) for records in frames for r in records.values()
    )
    goals = sum(s.goal.type == "image" for e in dataset.episodes for s in e.subtasks)
    return per_frame + goals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default="datasets/sample")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    root = Path(args.dataset)
    check_s = min(timed_check(root) for _ in range(args.repeats))
    validate_s = min(validate_dataset(root, quick=True).seconds for _ in range(args.repeats))
    files = image_files(root)
    print(
        f"{root}: {files} image files; existence check {check_s:.3f} s, validate --quick {validate_s:.3f} s"
    )
    print(
        f"RESULT check_s={check_s:.3f} files={files} validate_quick_s={validate_s:.3f} "
        f"ratio={validate_s / check_s:.1f}"
    )


if __name__ == "__main__":
    main()
