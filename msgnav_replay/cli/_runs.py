"""``msgnav-replay eval|score|report|compare``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..config import SUCCESS_RULES
from ..dataset import DatasetError
from ..eval import (
    MetricError,
    RecordError,
    RunComparison,
    RunFolder,
    compare_runs,
    default_html_path,
    format_comparison,
    format_summary,
    rooms_line,
    run_description,
    write_comparison_html,
    write_report,
)
from ..eval._runfolder import dumps_json

_RUN_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


class BadRunInput(click.ClickException):
    """A run folder or option that cannot be used: exit status 2."""

    exit_code = 2


def _run_errors(action):
    """Run ``action()``: record problems exit 2, broken metric invariants exit 1, each as one line."""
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
    default=200,
    show_default=True,
    help="Subtasks drawn in detail (all are listed).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Where to write (default: RUN_DIR/report.html).",
)
def report(run_dir: Path, dataset_path: Path | None, max_subtasks: int, out: Path | None) -> None:
    """Rebuild the self-contained report.html of RUN_DIR."""
    path = _run_errors(
        lambda: write_report(run_dir, out=out, dataset_path=dataset_path, max_subtasks=max_subtasks)
    )
    click.echo(f"wrote {path}")


@click.command()
@click.argument("run_a", type=_RUN_DIR)
@click.argument("run_b", type=_RUN_DIR)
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
    run_b: Path,
    html_path: str | None,
    success_distance: float | None,
    max_changes: int,
    as_json: bool,
) -> None:
    """Compare RUN_B with RUN_A: metric deltas, changed subtasks and their first differing decision."""
    comparison = _run_errors(lambda: compare_runs(run_a, run_b, success_distance=success_distance))
    if as_json:
        click.echo(json.dumps(_comparison_json(comparison), indent=2, sort_keys=True))
    else:
        click.echo(format_comparison(comparison, max_changes=max_changes))
    if html_path is not None:
        target = Path(html_path) if html_path else default_html_path(run_a, run_b)
        click.echo(f"wrote {write_comparison_html(comparison, target)}", err=True)


def _comparison_json(comparison: RunComparison) -> dict:
    """Metric deltas and changed subtasks as plain JSON (first differing call: index, reason, replies)."""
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
        "metrics": {
            m.name: {"a": m.a, "b": m.b, "delta": m.delta, "change": m.change} for m in comparison.metrics
        },
        "changes": changes,
    }
