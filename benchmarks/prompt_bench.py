"""``prompts bench`` against a full eval, in one run: what re-asking one template costs next to replaying the
whole dataset for the same change of template.

1. A reference run: ``eval DATASET`` with the bundled templates (not timed), its cache folder (replies,
   replay cache, the embedded model's text embeddings) its own.
2. ``bench_s``: ``prompts bench REF --template find_target --prompts VARIANT`` on a copy of the reference's
   cache folder: every find_target call of the reference re-rendered with the variant and asked anew,
   nothing replayed.
3. ``eval_s``: ``eval DATASET --prompts VARIANT`` on another copy: what the same change costs without the
   bench (navigation replayed; the calls before the first changed prompt, and the frames, from the cache).

4. ``eval_cold_s``: the same eval on an empty cache folder (every frame worked, every call asked).

The first two start from what the reference run left, as a prompt engineer's next command does.

The model is the embedded ``local/semantic`` (no network; ``--model local/oracle`` for the other embedded
one); the variant ``prompts/variants/no-object-list`` hides the key-object list, so the bench also prints
the precision it costs. ``local/semantic`` encodes each phrase it has not seen with its sentence model
(about 30 ms a phrase on this machine), and a variant's prompts bring new phrases: both the bench and the
eval pay that, each on its own copy of the cache.

    python benchmarks/prompt_bench.py [--dataset datasets/sample] [--model M] [--limit N] [--out DIR]

Last line: RESULT bench_s=<f> eval_s=<f> eval_cold_s=<f> ratio=<bench_s / eval_s>
ratio_cold=<bench_s / eval_cold_s> calls=<n> precision_ref=<f>
precision_variant=<f>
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
VARIANT = REPOSITORY / "prompts" / "variants" / "no-object-list"
COMMAND = [str(Path(sys.executable).parent / "msgnav-replay")]


def run(arguments: list[str], cache: Path) -> tuple[float, str]:
    """Run ``msgnav-replay ARGUMENTS`` with the cache folder ``cache`` (replies and embeddings); its wall
    time (s) and stdout. Exits on failure."""
    arguments = [*arguments, "--cache-dir", str(cache)]
    print("$ msgnav-replay " + " ".join(arguments), flush=True)
    started = time.perf_counter()
    environment = {**os.environ, "MSGNAV_CACHE_DIR": str(cache)}
    done = subprocess.run([*COMMAND, *arguments], capture_output=True, text=True, env=environment)
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return elapsed, done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(REPOSITORY / "datasets" / "sample"))
    parser.add_argument("--limit", type=int, default=None, help="Only the dataset's first N episodes.")
    parser.add_argument(
        "--model", default="local/semantic", help="The model of every run (embedded, no network)."
    )
    parser.add_argument("--out", default="/tmp/prompt-bench")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    limit = ["--limit", str(args.limit)] if args.limit else []
    common = ["--quiet", "--overwrite", "--model", args.model, *limit]
    reference = out / "reference"
    run(["eval", args.dataset, "--out", str(reference), *common], out / "cache-ref")
    shutil.copytree(out / "cache-ref", out / "cache-bench")
    shutil.copytree(out / "cache-ref", out / "cache-eval")
    bench = ["prompts", "bench", str(reference), "--template", "find_target", "--prompts", str(VARIANT)]
    bench += ["--model", args.model]
    bench_s, printed = run([*bench, "--json"], out / "cache-bench")
    figures = json.loads(printed)
    eval_s, _ = run(
        ["eval", args.dataset, "--out", str(out / "variant"), "--prompts", str(VARIANT), *common],
        out / "cache-eval",
    )
    eval_cold_s, _ = run(
        ["eval", args.dataset, "--out", str(out / "variant-cold"), "--prompts", str(VARIANT), *common],
        out / "cache-cold",
    )
    print(json.dumps(figures["paired"]))
    print(
        f"RESULT bench_s={bench_s:.1f} eval_s={eval_s:.1f} eval_cold_s={eval_cold_s:.1f} "
        f"ratio={bench_s / eval_s:.3f} ratio_cold={bench_s / eval_cold_s:.3f} "
        f"calls={figures['bench']['calls']} precision_ref={figures['reference']['precision']} "
        f"precision_variant={figures['bench']['precision']}"
    )


if __name__ == "__main__":
    main()
