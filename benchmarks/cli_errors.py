"""How long ``msgnav-replay eval`` takes to answer a command-line mistake (target: under 1 s).

Times, in fresh processes, ``eval /nonexistent`` (a missing dataset folder) and ``eval DATASET --set
vvd.nope=1`` (an unknown key), each the median of ``--repeats`` runs, against ``msgnav-replay --version``
(the interpreter and the command's own imports: what any answer costs). Both mistakes must exit 2. The
processes' CPU time (user + system) is printed beside the wall time: on a busy machine it is the steadier
figure.

    python benchmarks/cli_errors.py [--dataset datasets/sample] [--repeats 5]

Last line: RESULT nonexistent_s=<f> unknown_key_s=<f> version_s=<f>
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMAND = Path(sys.executable).parent / "msgnav-replay"


def _children_cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def median_seconds(
    arguments: list[str], repeats: int, expected_code: int, expected_text: str = ""
) -> tuple[float, float]:
    """Median wall and CPU time of ``msgnav-replay ARGUMENTS`` over ``repeats`` runs, each checked to exit
    ``expected_code`` with ``expected_text`` in its output."""
    walls, cpus = [], []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), _children_cpu_seconds()
        done = subprocess.run([str(COMMAND), *arguments], capture_output=True, text=True)
        walls.append(time.perf_counter() - start)
        cpus.append(_children_cpu_seconds() - cpu_start)
        if done.returncode != expected_code or expected_text not in done.stdout + done.stderr:
            raise SystemExit(
                f"msgnav-replay {' '.join(arguments)}: exit {done.returncode}, expected {expected_code}: "
                f"{done.stderr}"
            )
    return statistics.median(walls), statistics.median(cpus)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/sample")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    (version, version_cpu), (nonexistent, nonexistent_cpu), (unknown_key, unknown_key_cpu) = (
        median_seconds(arguments, args.repeats, code)
        for arguments, code in (
            (["--version"], 0),
            (["eval", "/nonexistent"], 2),
            (["eval", args.dataset, "--set", "vvd.nope=1"], 2),
        )
    )
    print(f"--version            {version:.3f} s (CPU {version_cpu:.3f} s)")
    for label, wall, cpu in (
        ("eval /nonexistent  ", nonexistent, nonexistent_cpu),
        ("eval --set vvd.nope", unknown_key, unknown_key_cpu),
    ):
        print(f"{label}  {wall:.3f} s (CPU {cpu:.3f} s, {wall / version:.2f} x --version)")
    print(f"RESULT nonexistent_s={nonexistent:.3f} unknown_key_s={unknown_key:.3f} version_s={version:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
