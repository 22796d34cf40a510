"""What a replay costs run after run: the same ``eval`` with the replay cache switched off and on, cold and
with its caches filled, and the command's start-up, side by side in one run of this script.

For each case (``two``: the first two episodes, 9 subtasks; ``whole``: every episode of the dataset) four
runs of ``msgnav-replay eval DATASET --model local/oracle`` in fresh processes, each with its own reply
cache folder under a temporary one:

    cold        --set replay_cache=false, empty reply cache      (every reply asked, every frame worked)
    cached      --set replay_cache=false, that reply cache again (no reply asked, every frame worked)
    cold_reuse  replay cache on, empty caches                    (frames worked once per run)
    cached_reuse  replay cache on, both caches filled            (nothing asked: every episode read back
                                                                  from its memo, ``replay._episode_memo``)

and, with ``--baseline COMMAND`` (another checkout's ``msgnav-replay``, e.g. the main branch's), that
command's cold run of the ``two`` case. The four runs' results must be identical (``results.parquet``
without its wall-clock column, ``decisions.jsonl`` without ``latency_s``; the cached runs' request and
cache-hit counters excepted). Start-up: the median of ``--repeats`` runs of ``msgnav-replay --help`` and of
``eval /nonexistent`` (exit 2). Wall time and CPU time (user + system of the process tree) are both
printed: on a shared machine the CPU time is the steadier figure, and ratios are taken within this run.

    speedup_cached = whole cold_s / whole cached_reuse_s        (goal >= 5)
    speedup_cold_two = baseline two cold_s / two cold_reuse_s     (goal >= 2; without --baseline: two cold_s)

    python benchmarks/replay_speed.py [DATASET] [--cases two whole] [--baseline OTHER/.venv/bin/msgnav-replay]

Last line: RESULT cold_s=<f> cached_s=<f> cold_reuse_s=<f> cached_reuse_s=<f> speedup_cached=<f>
two_cold_s=<f> two_cold_reuse_s=<f> two_cached_reuse_s=<f> baseline_two_cold_s=<f> speedup_cold_two=<f>
help_s=<f> missing_s=<f> (and the same with _cpu_s for CPU seconds)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
COMMAND = str(Path(sys.executable).parent / "msgnav-replay")
RUNS = ("cold", "cached", "cold_reuse", "cached_reuse")
CASES = {"two": ("--limit", "2"), "whole": ()}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(arguments: list[str], expected_code: int, env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall and CPU seconds of one process running ``arguments``, checked to exit ``expected_code``."""
    start, cpu_start = time.perf_counter(), _children_cpu_s()
    done = subprocess.run(arguments, capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - start, _children_cpu_s() - cpu_start
    if done.returncode != expected_code:
        raise SystemExit(f"{' '.join(arguments)} exited {done.returncode}:\n{done.stderr[-3000:]}")
    return wall, cpu


def median_timed(arguments: list[str], expected_code: int, repeats: int) -> tuple[float, float]:
    runs = [timed(arguments, expected_code) for _ in range(repeats)]
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)


def comparable(run: Path) -> tuple[list[dict], list[dict]]:
    """A run's results and decisions without the fields that differ between identical re-runs or with what
    the reply cache held before it."""
    dropped = {"wall_time_s", "vlm_requests", "cache_hits", "latency_s", "cache_hit", "requests"}
    results = [
        {k: v for k, v in row.items() if k not in dropped}
        for row in pq.read_table(run / "results.parquet").to_pylist()
    ]
    lines = (run / "decisions.jsonl").read_text().splitlines()
    decisions = [{k: v for k, v in json.loads(line).items() if k not in dropped} for line in lines]
    return results, decisions


def run_case(dataset: str, case: str, work: Path) -> dict[str, tuple[float, float]]:
    """The four runs of one case; checks their results are identical."""
    times: dict[str, tuple[float, float]] = {}
    for name in RUNS:
        cache = work / case / ("cache-reuse" if name.endswith("reuse") else "cache")
        extra = [] if name.endswith("reuse") else ["--set", "replay_cache=false"]
        out = work / case / name
        arguments = [COMMAND, "eval", dataset, "--model", "local/oracle", "--out", str(out), "--quiet"]
        arguments += ["--cache-dir", str(cache), *CASES[case], *extra]
        times[name] = timed(arguments, 0)
        print(f"{case:<6} {name:<13} {times[name][0]:8.2f} s (CPU {times[name][1]:8.2f} s)", flush=True)
    reference = comparable(work / case / "cold")
    for name in RUNS[1:]:
        if comparable(work / case / name) != reference:
            raise SystemExit(f"{case}: the {name} run's results differ from the cold run's")
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=str(ROOT / "datasets" / "sample"))
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=["two", "whole"])
    parser.add_argument("--baseline", default=None, help="another msgnav-replay to time the two case with")
    parser.add_argument("--repeats", type=int, default=3, help="start-up runs (median)")
    args = parser.parse_args()
    figures: dict[str, float] = {}
    help_s, help_cpu = median_timed([COMMAND, "--help"], 0, args.repeats)
    missing_s, missing_cpu = median_timed([COMMAND, "eval", "/nonexistent"], 2, args.repeats)
    print(f"--help        {help_s:.3f} s (CPU {help_cpu:.3f} s)")
    print(f"eval /missing {missing_s:.3f} s (CPU {missing_cpu:.3f} s)", flush=True)
    with tempfile.TemporaryDirectory(prefix="replay-speed-") as folder:
        work = Path(folder)
        if args.baseline:
            env = {**os.environ, "MSGNAV_CACHE_DIR": str(work / "baseline-cache")}
            arguments = [args.baseline, "eval", args.dataset, "--model", "local/oracle", "--quiet"]
            arguments += ["--out", str(work / "baseline"), *CASES["two"]]
            wall, cpu = timed(arguments, 0, env)
            figures["baseline_two_cold_s"], figures["baseline_two_cold_cpu_s"] = wall, cpu
            print(f"baseline two cold    {wall:8.2f} s (CPU {cpu:8.2f} s)", flush=True)
        for case in args.cases:
            prefix = "" if case == "whole" else f"{case}_"
            for name, (wall, cpu) in run_case(args.dataset, case, work).items():
                figures[f"{prefix}{name}_s"], figures[f"{prefix}{name}_cpu_s"] = wall, cpu
    for suffix in ("_s", "_cpu_s"):
        if "cold" + suffix in figures:
            cached = figures["cached_reuse" + suffix]
            figures["speedup_cached" + suffix[:-2]] = figures["cold" + suffix] / cached
        if "two_cold_reuse" + suffix in figures:
            before = figures.get("baseline_two_cold" + suffix, figures["two_cold" + suffix])
            figures["speedup_cold_two" + suffix[:-2]] = before / figures["two_cold_reuse" + suffix]
    figures.update(help_s=help_s, help_cpu_s=help_cpu, missing_s=missing_s, missing_cpu_s=missing_cpu)
    print("RESULT " + " ".join(f"{name}={value:.3f}" for name, value in figures.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
