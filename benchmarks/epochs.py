"""What an epoch of ``eval --epochs`` costs beyond the first, in one run: ``--epochs 1`` and ``--epochs 3``,
each on an empty cache folder of its own.

An epoch k >= 1 whose answers agree with epoch 0's (every call's answer parses to epoch 0's decision) is
read from epoch 0's record and its calls asked again, without replaying navigation; one that differs is
replayed. The embedded models answer every epoch alike, so on them every episode agrees and the figure is
the floor: what asking the calls again costs. ``extra_epoch_s`` = (three_s - one_s) / 2; ``ratio`` =
extra_epoch_s / one_s (1 where each epoch is a whole replay).

    python benchmarks/epochs.py [--dataset datasets/sample] [--model local/semantic] [--limit N]

Last line: RESULT one_s=<f> three_s=<f> extra_epoch_s=<f> ratio=<f> episodes=<n> episodes_agreeing=<n>
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
COMMAND = [str(Path(sys.executable).parent / "msgnav-replay")]


def timed_eval(arguments: list[str], cache: Path) -> float:
    """Wall time (s) of ``msgnav-replay eval ARGUMENTS`` with ``cache`` as its cache folder (replies, replay
    cache, embeddings). Exits on failure."""
    arguments = ["eval", *arguments, "--cache-dir", str(cache), "--quiet", "--overwrite"]
    print("$ msgnav-replay " + " ".join(arguments), flush=True)
    environment = {**os.environ, "MSGNAV_CACHE_DIR": str(cache)}
    started = time.perf_counter()
    done = subprocess.run([*COMMAND, *arguments], capture_output=True, text=True, env=environment)
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(REPOSITORY / "datasets" / "sample"))
    parser.add_argument("--model", default="local/semantic")
    parser.add_argument("--limit", type=int, default=None, help="Only the dataset's first N episodes.")
    parser.add_argument("--out", default="/tmp/epochs-bench")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    common = [args.dataset, "--model", args.model, *(["--limit", str(args.limit)] if args.limit else [])]
    one_s = timed_eval([*common, "--out", str(out / "one"), "--epochs", "1"], out / "cache-one")
    three_s = timed_eval([*common, "--out", str(out / "three"), "--epochs", "3"], out / "cache-three")
    report = json.loads((out / "three" / "epochs.json").read_text())
    episodes = len(json.loads((out / "three" / "manifest.json").read_text())["episode_ids"])
    agreeing = min(e["episodes_agreeing"] for e in report["epochs"][1:])
    extra = (three_s - one_s) / 2
    print(f"epoch 0 alone {one_s:.1f} s; three epochs {three_s:.1f} s; each later epoch {extra:.1f} s")
    print(
        f"RESULT one_s={one_s:.1f} three_s={three_s:.1f} extra_epoch_s={extra:.1f} ratio={extra / one_s:.3f} "
        f"episodes={episodes} episodes_agreeing={agreeing}"
    )


if __name__ == "__main__":
    main()
