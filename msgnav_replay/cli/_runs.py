"""``msgnav-replay score|report|compare``. The run modules (pyarrow, numpy, pydantic) are imported in the
commands' bodies: a usage error or a missing run folder answers before them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..names import SUCCESS_RULES

if TYPE_CHECKING:
    from ..eval import RunComparison

_RUN_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


class BadRunInput(click.ClickException):
    """A run folder or option that cannot be used: exit status 2."""

    exit_code = 2


def _run_errors(action):
    """Run ``action()``: record problems exit 2, broken metric invariants exit 1, each as one line."""
    from ..dataset import DatasetError
    from ..eval import MetricError, RecordError

    try:
        return action()
    except (RecordError, DatasetError) as error:
        raise BadRunInput(str(error)) from None
    except MetricError as error:
        raise click.ClickException(f"metric check failed: {error}") from None


@click.command()
@click.argument("run_dir", type=_RUN_DIR)
@click.option(
    "--success-distance",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Success distance in metres (default: the run's, from its manifest).",
)
@click.option(
    "--write",
    is_flag=True,
    help="Rewrite results.parquet, decisions.jsonl and summary.json at this distance.",
)
@click.option(
    "--success-rule",
    type=click.Choice(SUCCESS_RULES),
    default=None,
    help="stop: the agent must stop (STOP) within the distance (GOAT-Bench); any-stop: the distance where "
    "the subtask ended, STOP or not (MSGNav's public code). Default: the run's, from its manifest.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def score(
    run_dir: Path, success_distance: float | None, success_rule: str | None, write: bool, as_json: bool
) -> None:
    """Recompute the metrics of RUN_DIR from its own records (no VLM); writes nothing unless --write.
    Exit 1 when the run is incomplete (the figures then cover the finished subtasks only)."""
    from ..eval import RunFolder, format_summary, rooms_line, run_description
    from ..eval._runfolder import dumps_json

    folder = RunFolder(run_dir)
    results, decisions, summary = _run_errors(
        lambda: folder.score(success_distance=success_distance, success_rule=success_rule)
    )
    progress = _run_errors(lambda: folder.completeness(results))
    if write and progress.complete:
        _run_errors(lambda: folder.write_scores(results, decisions, summary))
    manifest = folder.read_manifest()
    rooms = rooms_line(manifest)
    described = run_description({**manifest, "success_rule": summary["success_rule"]})
    text = f"{described}\n{format_summary(summary)}" + (f"\n{rooms}" if rooms else "")
    click.echo(dumps_json(summary) if as_json else text)
    if not progress.complete:
        dataset = folder.read_manifest().get("dataset_path", "DATASET")
        raise click.ClickException(
            f"incomplete run: {progress.describe()} finished; the figures cover those only"
            f"{' and nothing was written' if write else ''}. "
            f"Finish it with: msgnav-replay eval {dataset} --resume {folder.path}"
        )
    if write:
        click.echo(f"wrote {folder.path}/summary.json, results.parquet, decisions.jsonl", err=True)


@click.command()
@click.argument("run_dir", type=_RUN_DIR)
@click.option(
    "--dataset",
    "dataset_path",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Dataset for the nav maps (default: the manifest's dataset_path).",
)
@click.option(
    "--max-subtasks",
    type=click.IntRange(min=0),
    default=None,
    help="Subtasks drawn on the episode pages, in run order (default: all; all are listed in the index).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Where to write the index (default: RUN_DIR/report.html; the pages go into the folder of its name).",
)
def report(run_dir: Path, dataset_path: Path | None, max_subtasks: int | None, out: Path | None) -> None:
    """Rebuild the report of RUN_DIR: report.html (the index) and its folder report/ (a page per episode)."""
    from ..eval import write_report

    path = _run_errors(
        lambda: write_report(run_dir, out=out, dataset_path=dataset_path, max_subtasks=max_subtasks)
    )
    click.echo(f"wrote {path}")


@click.command()
@click.argument("run_a", type=_RUN_DIR)
@click.argument("runs", nargs=-1, required=True, type=_RUN_DIR)
@click.option(
    "--allow-mismatch",
    is_flag=True,
    help="Compare runs on a different dataset or episode set anyway, over the subtasks both hold.",
)
@click.option(
    "--html",
    "html_path",
    type=click.Path(dir_okay=False),
    is_flag=False,
    flag_value="",
    default=None,
    help="Also write the comparison as a self-contained HTML page: to PATH, or without a PATH into RUN_A "
    "as compare-RUN_B.html.",
)
@click.option(
    "--success-distance",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Score both runs at this distance in metres (default: each run's own).",
)
@click.option(
    "--max-changes",
    type=click.IntRange(min=0),
    default=50,
    show_default=True,
    help="Changed subtasks printed (the HTML lists all).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the metric deltas and changes as JSON.")
def compare(
    run_a: Path,
    runs: tuple[Path, ...],
    allow_mismatch: bool,
    html_path: str | None,
    success_distance: float | None,
    max_changes: int,
    as_json: bool,
) -> None:
    """Compare RUN_B (and more runs) with RUN_A: paired differences with 95 % intervals and verdicts.

    Each run is compared with the first: what the runs vary, the paired differences, metric deltas, changed
    subtasks and their first differing decision. Runs on a different dataset or episode set are refused
    (exit 2) unless --allow-mismatch."""
    from ..eval import compare_runs, default_html_path, format_comparison, format_runs, write_comparison_html

    mismatched = _protocol_check(run_a, runs, allow_mismatch)
    comparisons = [
        _run_errors(
            lambda run=run: compare_runs(
                run_a, run, success_distance=success_distance, matched_only=run in mismatched
            )
        )
        for run in runs
    ]
    if as_json:
        payload = _comparison_json(comparisons[0])
        if len(comparisons) > 1:
            payload = {**payload, "base": str(run_a), "runs": [_comparison_json(c) for c in comparisons]}
        click.echo(json.dumps(payload, indent=2, sort_keys=True))
    elif len(comparisons) == 1:
        click.echo(format_comparison(comparisons[0], max_changes=max_changes))
    else:
        click.echo(format_runs(comparisons, max_changes=max_changes))
    if html_path is not None:
        target = Path(html_path) if html_path else default_html_path(run_a, runs[0])
        click.echo(f"wrote {write_comparison_html(comparisons, target)}", err=True)


def _protocol_check(run_a: Path, runs: tuple[Path, ...], allow_mismatch: bool) -> set[Path]:
    """Refuse (exit 2, one line) runs on other data than RUN_A's unless allowed; returns the runs that
    differ (then compared over the subtasks both hold). Reads the manifests only, so a refusal is quick."""
    from ..eval import ProtocolMismatch, data_mismatch, read_manifest

    mismatched = set()
    try:
        base = read_manifest(run_a)
        for run in runs:
            mismatch = data_mismatch(base, read_manifest(run))
            if mismatch and not allow_mismatch:
                raise BadRunInput(
                    f"{run} is not comparable with {run_a}: {mismatch} "
                    "(--allow-mismatch compares the subtasks both hold)"
                )
            if mismatch:
                mismatched.add(run)
    except ProtocolMismatch as error:
        raise BadRunInput(str(error)) from None
    return mismatched


def _comparison_json(comparison: RunComparison) -> dict:
    """Metric deltas and changed subtasks as plain JSON (first differing call: index, reason, replies)."""
    from ..eval import paired_json

    changes = []
    for change in comparison.changes:
        difference = change.first_difference
        changes.append(
            {
                "episode_id": change.episode_id,
                "subtask_index": change.subtask_index,
                "kind": change.kind,
                "first_difference": None
                if difference is None
                else {
                    "index": difference.index,
                    "reason": difference.reason,
                    "a": None
                    if difference.a is None
                    else {"raw_reply": difference.a.raw_reply, "decision": difference.a.decision},
                    "b": None
                    if difference.b is None
                    else {"raw_reply": difference.b.raw_reply, "decision": difference.b.decision},
                },
            }
        )
    return {
        "run_a": comparison.run_a,
        "run_b": comparison.run_b,
        "notes": comparison.notes,
        "varies": comparison.protocol.varies,
        "paired": paired_json(comparison.paired),
        "metrics": {
            m.name: {"a": m.a, "b": m.b, "delta": m.delta, "change": m.change} for m in comparison.metrics
        },
        "changes": changes,
    }
