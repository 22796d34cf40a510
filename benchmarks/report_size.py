"""What a report weighs per subtask, images included (issue: at most a tenth of the report before its
images became files, and the sample's whole report under 3 MB).

Runs ``eval`` on the sample's first two episodes (9 subtasks; on an empty cache folder of its own), then
sums the bytes of every file the report is made of: the index ``report.html`` and the folder beside it (the
episode pages, their images, the style sheet and the page script). ``ratio`` is the bytes per subtask
against those of the same two-episode run's report at commit d5016b3, which inlined each call's images:
2,496,332 bytes for 9 subtasks (measured then with this script's sum), a figure that is fixed because that
report is. ``--sample`` measures the whole sample's report as well (about 2 minutes more).

    python benchmarks/report_size.py [--dataset datasets/sample] [--sample]

Last line: RESULT report_bytes=<n> subtasks=<n> bytes_per_subtask=<n> ratio=<f> [sample_bytes=<n>
sample_subtasks=<n>]
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from epochs import REPOSITORY, timed_eval

INLINED_BYTES_PER_SUBTASK = 2_496_332 / 9
"""The two-episode run's report per subtask at d5016b3 (images inlined into each call's table row)."""


def report_files(run: Path) -> dict[str, int]:
    """Bytes of each part of a run's report: the index, the episode pages, the images and the rest (the
    style sheet and the page script)."""
    folder = run / "report"
    parts = {"index": (run / "report.html").stat().st_size, "episodes": 0, "images": 0, "assets": 0}
    for path in folder.rglob("*"):
        if path.is_file():
            where = path.relative_to(folder).parts
            parts[where[0] if len(where) > 1 else "assets"] += path.stat().st_size
    return parts


def measured(run: Path) -> tuple[int, int]:
    """(report bytes, subtasks) of a run, each part printed."""
    parts = report_files(run)
    subtasks = json.loads((run / "summary.json").read_text())["overall"]["subtasks"]
    total = sum(parts.values())
    print(f"{run.name}: {total} bytes for {subtasks} subtasks ({total / subtasks:.0f} a subtask): {parts}")
    return total, subtasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(REPOSITORY / "datasets" / "sample"))
    parser.add_argument("--sample", action="store_true", help="Measure the whole sample's report too.")
    parser.add_argument("--out", default="/tmp/report-size-bench")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    timed_eval([args.dataset, "--limit", "2", "--out", str(out / "two")], out / "cache")
    total, subtasks = measured(out / "two")
    per_subtask = total / subtasks
    result = (
        f"RESULT report_bytes={total} subtasks={subtasks} bytes_per_subtask={per_subtask:.0f} "
        f"ratio={per_subtask / INLINED_BYTES_PER_SUBTASK:.4f}"
    )
    if args.sample:
        timed_eval([args.dataset, "--out", str(out / "sample")], out / "cache")
        sample_total, sample_subtasks = measured(out / "sample")
        result += f" sample_bytes={sample_total} sample_subtasks={sample_subtasks}"
    print(result)


if __name__ == "__main__":
    main()
