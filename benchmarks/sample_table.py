"""The README's result table: every run it reports, evaluated on one dataset with one command each.

Each row is one ``msgnav-replay eval`` (printed before it runs, so any figure can be reproduced alone);
the run folders stay under ``--out``. The embedded providers are deterministic, so a second run of this
script gives the same figures; only the wall time differs.

    python benchmarks/sample_table.py [--dataset datasets/sample] [--out runs/table] [--only NAME,...]

Last line: RESULT <name>_sr=<f> <name>_spl=<f> ... for every row run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Row:
    name: str
    """Short name, used for the run folder and in the RESULT line."""
    what: str
    """What the row measures, as the README's table says it."""
    arguments: tuple[str, ...]
    """Arguments of ``msgnav-replay eval`` after the dataset."""


ORACLE = ("--model", "local/oracle")
EXPLORE = ("--mode", "explore")
PUBLIC_VVD = ("--config", "configs/vvd-public-code.toml")

ROWS = (
    Row("semantic_route", "local/semantic, route", ()),
    Row("semantic_explore", "local/semantic, explore", EXPLORE),
    Row("oracle_route", "local/oracle, route", ORACLE),
    Row("oracle_explore", "local/oracle, explore", ORACLE + EXPLORE),
    Row("oracle_novvd_route", "local/oracle --no-vvd, route", ORACLE + ("--no-vvd",)),
    Row("oracle_novvd_explore", "local/oracle --no-vvd, explore", ORACLE + EXPLORE + ("--no-vvd",)),
    Row("oracle_noavu_route", "local/oracle --no-avu, route", ORACLE + ("--no-avu",)),
    Row("oracle_publicvvd_route", "local/oracle, vvd-public-code profile, route", ORACLE + PUBLIC_VVD),
    Row(
        "oracle_publicvvd_explore",
        "local/oracle, vvd-public-code profile, explore",
        ORACLE + EXPLORE + PUBLIC_VVD,
    ),
    Row(
        "semantic_gtrooms_route",
        "local/semantic with ground-truth rooms, route",
        ("--set", "perception.rooms=ground-truth"),
    ),
    Row("semantic_nokss_route", "local/semantic --no-kss, route", ("--no-kss",)),
    Row("semantic_nodeonly_route", "local/semantic --graph node-only, route", ("--graph", "node-only")),
    Row("semantic_text_route", "local/semantic --graph text, route", ("--graph", "text")),
    Row("semantic_noclr_explore", "local/semantic --no-clr, explore", EXPLORE + ("--no-clr",)),
)


def figures(summary: dict) -> dict[str, float]:
    """SR, SPL and SR at 1.0 m of a run's summary.json, and its key images per find-target query."""
    overall = summary["overall"]
    row = {"sr": overall["sr"], "spl": overall["spl"], "sr1": overall["sr_at_threshold"]["1.0"]}
    key_images = summary.get("kss", {}).get("key_images_per_query")
    if key_images is not None:
        row["key_images"] = key_images
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/sample")
    parser.add_argument("--out", default="runs/table")
    parser.add_argument("--only", default=None, help="Comma-separated row names (default: all).")
    args = parser.parse_args()
    wanted = set(args.only.split(",")) if args.only else {row.name for row in ROWS}
    unknown = wanted - {row.name for row in ROWS}
    if unknown:
        print(f"unknown rows: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    command = shutil.which("msgnav-replay", path=str(Path(sys.executable).parent)) or "msgnav-replay"
    results: dict[str, dict[str, float]] = {}
    print("| run | SR | SPL | SR@1.0 m | key images per query | wall s |\n|---|---|---|---|---|---|")
    for row in (row for row in ROWS if row.name in wanted):
        folder = Path(args.out) / row.name
        argv = [command, "eval", args.dataset, *row.arguments, "--out", str(folder), "--overwrite", "--quiet"]
        print(f"<!-- {' '.join(argv[1:])} -->", flush=True)
        started = time.perf_counter()
        completed = subprocess.run(argv, capture_output=True, text=True)
        wall = time.perf_counter() - started
        if completed.returncode != 0:
            print(completed.stderr[-2000:], file=sys.stderr)
            return completed.returncode
        results[row.name] = figures(json.loads((folder / "summary.json").read_text()))
        row_figures = results[row.name]
        key_images = f"{row_figures['key_images']:.2f}" if "key_images" in row_figures else "-"
        print(
            f"| {row.what} | {row_figures['sr']:.3f} | {row_figures['spl']:.3f} | {row_figures['sr1']:.3f} "
            f"| {key_images} | {wall:.0f} |",
            flush=True,
        )
    pairs = [
        f"{name}_{key}={value:.4f}"
        for name, row_figures in results.items()
        for key, value in row_figures.items()
    ]
    print("RESULT " + " ".join(pairs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
