"""docs/protocols.md's table: what each deviation from the paper and the public code is worth on a dataset.

Every row of the table is one choice (success rule, verification views, vocabulary, ...). Its effect is
measured with ``local/oracle`` and ``local/semantic`` in route mode: the default protocol against the
default with that one row set as the public code sets it (the ``msgnav-code`` profile's value), in SR at
the dataset's success distance. The three profiles are run whole too. A row whose figure cannot change
with the embedded providers (they do not sample, read no step line) or cannot be set in a replay says so
instead of a figure.

Each run is one ``msgnav-replay eval`` (printed before it runs, so any figure can be reproduced alone); the
success-rule row re-scores the default run (``msgnav-replay score RUN --success-rule any-stop``). The
embedded providers are deterministic, so the figures repeat; the reply cache makes a second pass cheap.

    python benchmarks/protocols.py [--dataset datasets/sample] [--out runs/protocols] [--only ROW,...]
        [--models oracle,semantic] [--reuse]

``--reuse`` keeps a run folder that already holds a finished run (summary.json) instead of running it
again: for figures measured earlier, with the same code.

Last line: RESULT rows=<n> measured=<n> <model>_<row>_sr=<f> <model>_<row>_delta=<f> ... (delta: SR of
the row's variant minus the default's).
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

MODELS = {"oracle": "local/oracle", "semantic": "local/semantic"}


@dataclass(frozen=True)
class Row:
    name: str
    """Short name: the run folder and the RESULT keys."""
    what: str
    """The row of docs/protocols.md."""
    arguments: tuple[str, ...] | None
    """Arguments of ``msgnav-replay eval`` after the default's that set the row as the public code does;
    None: not run (see ``why_not``)."""
    why_not: str = ""
    """Why the row has no figure, when ``arguments`` is None."""
    rescore: str | None = None
    """A success rule to re-score the default run under, instead of a run."""


def sets(*pairs: str) -> tuple[str, ...]:
    return tuple(part for pair in pairs for part in ("--set", pair))


ROWS = (
    Row("success_rule", "1 success rule", None, rescore="any-stop"),
    Row("perception", "2 perception", None, "needs YOLO-World weights (perception.plugin=yolo-world)"),
    Row("verification", "3 verification", sets("reasoning.verify_views=recent", "reasoning.verify_steps=5")),
    Row("vocabulary", "4 initial vocabulary", sets("graph.initial_vocabulary=scene")),
    Row(
        "admission",
        "5 admission filters",
        sets("graph.inclusion_radius=3.5", "graph.max_box_fraction=0.5"),
    ),
    Row("answer_set", "6 find-target answers", sets("reasoning.view_labels=none")),
    Row(
        "answer_set_wide",
        "6 find-target answers (before: any listed object)",
        sets("reasoning.answer_set=listed", "reasoning.view_labels=all"),
    ),  # fmt: skip
    Row("sampling", "7 sampling", None, "the embedded providers do not sample: 0 by construction"),
    Row("centre_cue", "8 image goals (no cue: the paper)", sets("prompts.image_goal_centre_cue=false")),
    Row("self_edges", "9 self-edges", sets("kss.self_edges=true")),
    Row("frontiers", "10 frontiers", sets("navigation.depth_max=1.7", "reasoning.frontier_memory=false")),
    Row("route_hint", "11 route mode", None, "the embedded providers read no step line: 0 by construction"),
    Row("profile_paper", "profile paper", ("--protocol", "paper")),
    Row("profile_code", "profile msgnav-code", ("--protocol", "msgnav-code")),
)


def overall_sr(folder: Path) -> float:
    return json.loads((folder / "summary.json").read_text())["overall"]["sr"]


def run_eval(command: str, dataset: str, arguments: tuple[str, ...], folder: Path, reuse: bool) -> float:
    """SR of one eval (printed first), or of the finished run already in ``folder`` with ``reuse``."""
    argv = [command, "eval", dataset, *arguments, "--out", str(folder), "--overwrite", "--quiet"]
    print(f"<!-- {' '.join(argv[1:])} -->", flush=True)
    if not (reuse and (folder / "summary.json").is_file()):
        completed = subprocess.run(argv, capture_output=True, text=True)
        if completed.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} failed:\n{completed.stderr[-2000:]}")
    return overall_sr(folder)


def rescored_sr(command: str, folder: Path, rule: str) -> float:
    argv = [command, "score", str(folder), "--success-rule", rule, "--json"]
    print(f"<!-- {' '.join(argv[1:])} -->", flush=True)
    completed = subprocess.run(argv, capture_output=True, text=True, check=True)
    return json.loads(completed.stdout)["overall"]["sr"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/sample")
    parser.add_argument("--out", default="runs/protocols")
    parser.add_argument("--only", default=None, help="Comma-separated row names (default: all).")
    parser.add_argument("--models", default="oracle,semantic", help="Comma-separated: oracle, semantic.")
    parser.add_argument("--reuse", action="store_true", help="Keep finished runs already in --out.")
    args = parser.parse_args()
    wanted = set(args.only.split(",")) if args.only else {row.name for row in ROWS}
    models = args.models.split(",")
    unknown = (wanted - {row.name for row in ROWS}) | (set(models) - set(MODELS))
    if unknown:
        print(f"unknown rows or models: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    command = shutil.which("msgnav-replay", path=str(Path(sys.executable).parent)) or "msgnav-replay"
    out = Path(args.out)
    figures: dict[str, float] = {}
    print("| row | " + " | ".join(f"{m} SR (delta)" for m in models) + " |")
    print("|---|" + "---|" * len(models))
    started = time.perf_counter()
    defaults = {}
    for model in models:
        defaults[model] = run_eval(
            command, args.dataset, ("--model", MODELS[model]), out / f"{model}_default", args.reuse
        )
        figures[f"{model}_default_sr"] = defaults[model]
    print("| default | " + " | ".join(f"{defaults[m]:.3f}" for m in models) + " |", flush=True)
    measured = 0
    for row in (row for row in ROWS if row.name in wanted):
        if row.arguments is None and row.rescore is None:
            print(f"| {row.what} | " + " | ".join(row.why_not for _ in models) + " |", flush=True)
            continue
        cells = []
        for model in models:
            if row.rescore is not None:
                sr = rescored_sr(command, out / f"{model}_default", row.rescore)
            else:
                arguments = ("--model", MODELS[model], *row.arguments)
                sr = run_eval(command, args.dataset, arguments, out / f"{model}_{row.name}", args.reuse)
            figures[f"{model}_{row.name}_sr"] = sr
            figures[f"{model}_{row.name}_delta"] = sr - defaults[model]
            cells.append(f"{sr:.3f} ({sr - defaults[model]:+.3f})")
        measured += 1
        print(f"| {row.what} | " + " | ".join(cells) + " |", flush=True)
    print(f"wall {time.perf_counter() - started:.0f} s", file=sys.stderr)
    pairs = " ".join(f"{key}={value:.4f}" for key, value in figures.items())
    print(f"RESULT rows={len([r for r in ROWS if r.name in wanted])} measured={measured} {pairs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
