"""``msgnav-replay eval``: replay a dataset, run MSGNav on it, leave a run folder."""

from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path

import click

from ..errors import DatasetError, check_dataset_folder
from ..names import CACHE_POLICIES, DEFAULT_PROTOCOL, DEFAULT_STOP_AFTER, GRAPH_VARIANTS, REPLAY_MODES
from ._options import PROMPTS_OPTION, RAY_ADDRESS_OPTION, config_options

EXIT_DONE, EXIT_EPISODES_FAILED, EXIT_BAD_INPUT, EXIT_STOPPED, EXIT_CACHE_MISS = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130
"""Ctrl-C: the episodes in flight were abandoned, their threads still running (see ``cli.entrypoint``)."""


def _default_run_dir(dataset: str, model: str) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{Path(dataset).resolve().name}-{model.replace('/', '_')}-{stamp}"


@click.command("eval")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option(
    "--model",
    default=None,
    help="litellm model id, e.g. openai/gpt-4o-2024-08-06; default local/semantic "
    "(an embedded baseline, not a VLM); local/oracle is the ground-truth upper bound.",
)
@click.option("--api-base", default=None, help="Base URL of an OpenAI-compatible server (vLLM, llama.cpp).")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Run folder to create (default runs/DATASET-MODEL-TIME).",
)
@click.option(
    "--mode",
    type=click.Choice(REPLAY_MODES),
    default="route",
    show_default=True,
    help="route: follow the recorded routes (open-loop); explore: move by the agent's own decisions.",
)
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Only the first N episodes.")
@click.option("--episodes", default=None, help="Comma-separated episode ids to evaluate.")
@click.option(
    "--concurrency",
    type=click.IntRange(min=1),
    default=None,
    help="Episodes in progress at once, their VLM calls waiting together (default: --workers, else 1). "
    "Results are identical for any value.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Processes (Ray actors with --executor ray) sharing those episodes, for the CPU side "
    "(default: min(--concurrency, cores); on Ray the cluster's CPUs).",
)
@click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="local: threads and processes of this machine; ray: Ray actors on a cluster "
    "(pip install -e '.[ray]').",
)
@RAY_ADDRESS_OPTION
@click.option(
    "--rpm", type=click.IntRange(min=1), default=None, help="Requests per minute, over the whole run."
)
@click.option(
    "--tpm",
    type=click.IntRange(min=1),
    default=None,
    help="Tokens per minute over the whole run (prompt tokens + max_tokens per request).",
)
@click.option(
    "--max-cost",
    type=click.FloatRange(min=0.0),
    default=None,
    help="Stop cleanly (exit 3; --resume continues, paid replies are in the cache) before a request would "
    "take what the run paid past this many USD.",
)
@click.option(
    "--max-invalid-rate",
    type=click.FloatRange(min=0.0, max=1.0),
    default=None,
    help="Stop (exit 2, the template named; --resume continues) once a template's answers that stayed "
    "invalid exceed this share of its calls (default 0.2, vlm.max_invalid_rate; 1 never stops).",
)
@click.option(
    "--price-in",
    type=click.FloatRange(min=0.0),
    default=None,
    help="USD per million prompt tokens, for a model litellm cannot price (with --price-out): what "
    "--max-cost and the estimate count.",
)
@click.option(
    "--price-out", type=click.FloatRange(min=0.0), default=None, help="USD per million reply tokens."
)
@click.option(
    "--dry-run",
    is_flag=True,
    help="Print the estimate (subtasks, calls and tokens per template, replies cached, cost, time) and stop: "
    "nothing is asked or written.",
)
@click.option(
    "--estimate-from",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="A run folder whose calls, tokens and latency the estimate scales (default: the routes' stations).",
)
@click.option(
    "--reference",
    "reference_dir",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="A run of the same code, dataset and configuration under other templates (the prompts being "
    "iterated on): an episode whose calls, rendered with this run's templates from the run's recorded "
    "variables, all answer as they did there is read from it, not replayed.",
)
@click.option(
    "--resume",
    "resume_dir",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="Finish an interrupted run in this folder with its recorded configuration.",
)
@click.option(
    "--epochs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Repeat the run N times, each epoch with its own replies (the epoch in the cache key from 1 on; "
    "epoch k in OUT/epochs/k), and report each epoch's SR and SPL with their mean, std and interval.",
)
@click.option(
    "--retry",
    type=click.Choice(["errors", "invalid"]),
    default=None,
    help="With --resume: re-ask only the calls that failed (errors: HTTP errors after retries) or whose "
    "replies failed to parse (invalid); every other call replays from the cache.",
)
@click.option(
    "--cache",
    "cache_policy",
    type=click.Choice(CACHE_POLICIES),
    default=None,
    help="Reply-cache policy (default read-write).",
)
@click.option(
    "--cache-dir",
    default=None,
    help="Reply-cache folder (default $MSGNAV_CACHE_DIR, else the per-user cache folder; "
    "msgnav-replay cache stats says where).",
)
@click.option(
    "--cache-file",
    type=click.Path(dir_okay=False, exists=True),
    default=None,
    help="A reply cassette (msgnav-replay cache export) read in front of the cache, never written; "
    "with --cache read-only a CI fixture.",
)
@PROMPTS_OPTION
@config_options("vvd.radii=[0.5,1.0]")
@click.option(
    "--graph",
    "graph_variant",
    type=click.Choice(GRAPH_VARIANTS),
    default=None,
    help="Scene-graph variant (paper Table 4).",
)
@click.option(
    "--no-vvd", is_flag=True, help="End at the nearest traversable point instead of VVD's viewpoint."
)
@click.option("--no-avu", is_flag=True, help="Disable the Adaptive Vocabulary Update.")
@click.option("--no-clr", is_flag=True, help="Disable Closed-Loop Reasoning (decision memory).")
@click.option("--no-kss", is_flag=True, help="Send the full graph instead of the key subgraph.")
@click.option("--fail-fast", is_flag=True, help="Stop at the first failure instead of recording it.")
@click.option(
    "--skip-broken",
    is_flag=True,
    help="Replay the episodes whose images are sound; those with a missing or broken image are skipped "
    "and reported apart from SR (default: exit 2 before the run, naming the file).",
)
@click.option(
    "--stop-after-errors",
    type=click.IntRange(min=1),
    default=None,
    metavar="N",
    help="Stop the run (resumable) after N VLM requests in a row fail in a way retrying cannot mend: "
    f"authentication, permission, unknown model, connection refused (default {DEFAULT_STOP_AFTER}).",
)
@click.option("--overwrite", is_flag=True, help="Replace the run already in --out (the reply cache is kept).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def eval_command(
    dataset: str,
    model: str | None,
    api_base: str | None,
    out_dir: str | None,
    mode: str,
    limit: int | None,
    episodes: str | None,
    concurrency: int | None,
    workers: int | None,
    executor: str,
    ray_address: str | None,
    rpm: int | None,
    tpm: int | None,
    max_cost: float | None,
    max_invalid_rate: float | None,
    price_in: float | None,
    price_out: float | None,
    dry_run: bool,
    estimate_from: str | None,
    reference_dir: str | None,
    resume_dir: str | None,
    epochs: int,
    retry: str | None,
    cache_policy: str | None,
    cache_dir: str | None,
    cache_file: str | None,
    prompts_dir: str | None,
    protocol: str | None,
    config_file: str | None,
    overrides: tuple[str, ...],
    graph_variant: str | None,
    no_vvd: bool,
    no_avu: bool,
    no_clr: bool,
    no_kss: bool,
    fail_fast: bool,
    skip_broken: bool,
    stop_after_errors: int | None,
    overwrite: bool,
    quiet: bool,
) -> None:
    """Replay DATASET and run MSGNav on it. Exit 0 done, 1 some episodes failed, 2 bad input or a model
    that cannot be asked (checked before the run starts, and stopping it when it stops answering), a template
    error or a template whose answers mostly fail to parse (--max-invalid-rate), 3 stopped at --max-cost, 4 a
    call that --cache read-only has no reply for."""
    flags = []
    for value, key in (
        (model, "vlm.model"),
        (api_base, "vlm.api_base"),
        (cache_policy, "vlm.cache_policy"),
        (cache_dir, "vlm.cache_dir"),
        (cache_file, "vlm.cache_file"),
        (price_in, "vlm.price_in_per_mtok"),
        (price_out, "vlm.price_out_per_mtok"),
        (prompts_dir, "prompts.templates_dir"),
        (graph_variant, "graph.variant"),
        (max_invalid_rate, "vlm.max_invalid_rate"),
    ):
        if value is not None:
            flags.append((key, value))
    for flag, key in (
        (no_vvd, "vvd.enabled"),
        (no_avu, "reasoning.avu"),
        (no_clr, "reasoning.clr"),
        (no_kss, "kss.enabled"),
    ):
        if flag:
            flags.append((key, False))
    try:  # the dataset folder before any import: pydantic and numpy alone take half a second
        check_dataset_folder(dataset)
    except DatasetError as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(EXIT_BAD_INPUT)
    from ..config import ConfigError, load_config
    from ..dataset import Dataset
    from ..processes import start_worker_server
    from ..templates import PromptError

    try:  # options and paths next: the replay's imports (torch, litellm, open3d) take seconds
        if resume_dir is not None and (flags or overrides or config_file or protocol):
            raise ConfigError(
                "--resume continues a run with its recorded configuration: drop the configuration options"
            )
        config = load_config(config_file, overrides, protocol=protocol or DEFAULT_PROTOCOL)
        for key, value in flags:
            section, name = key.split(".")
            setattr(getattr(config, section), name, value)
        Dataset(dataset)
        if resume_dir is None:  # a resumed run's templates are checked with its recorded configuration
            check_templates(config)
    except (ConfigError, DatasetError, PromptError) as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(EXIT_BAD_INPUT)

    if executor == "local":  # before the replay's imports: the workers' imports run beside them
        start_worker_server(concurrency, workers, remote_model=not config.vlm.model.startswith("local/"))
    from tqdm import tqdm

    # The first of the bar's phases (loading, checking images, subtasks): the imports take seconds.
    loading = tqdm(desc="loading", bar_format="{desc} ({elapsed})", disable=quiet, file=sys.stderr)
    from ..eval import RecordError
    from ..replay import (
        EpisodeFailure,
        EvalInputError,
        EvalOptions,
        TooManyInvalidAnswers,
        logs_above_progress_bar,
        run_epochs,
        run_evaluation,
    )
    from ..vlm import CacheMissError, RequestLimits, VLMUnrecoverableError

    loading.close()

    options = EvalOptions(
        mode=mode,
        limit=limit,
        concurrency=concurrency,
        workers=workers,
        executor=executor,
        ray_address=ray_address,
        limits=RequestLimits(rpm=rpm, tpm=tpm, max_cost_usd=max_cost),
        fail_fast=fail_fast,
        skip_broken=skip_broken,
        overwrite=overwrite,
        progress=not quiet,
        **({} if stop_after_errors is None else {"stop_after_errors": stop_after_errors}),
        episode_ids=tuple(e.strip() for e in episodes.split(",") if e.strip()) if episodes else None,
        estimate_from=estimate_from,
        reference=reference_dir,
        dry_run=dry_run,
        retry=retry,
    )
    run_dir = (
        Path(resume_dir)
        if resume_dir
        else Path(out_dir)
        if out_dir
        else _default_run_dir(dataset, config.vlm.model)
    )
    run_arguments = {
        "command_line": sys.argv,
        "resume": resume_dir is not None,
        "announce": lambda estimate: click.echo("\n".join(estimate.table()) if dry_run else estimate.line()),
    }
    across: dict = {}
    try:
        if epochs > 1 and resume_dir is not None:
            raise EvalInputError(
                "--epochs starts a run: resume each epoch's folder (OUT/epochs/k) on its own"
            )
        with logs_above_progress_bar():
            if epochs > 1:
                outcomes, across = run_epochs(dataset, run_dir, config, options, epochs, **run_arguments)
                outcome = outcomes[-1] if not across else outcomes[0]
            else:
                outcome = run_evaluation(dataset, run_dir, config, options, **run_arguments)
    except (ConfigError, DatasetError, EvalInputError, RecordError) as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(EXIT_BAD_INPUT)
    except TooManyInvalidAnswers as error:
        click.echo(
            f"error: {error}; the run stopped, finished episodes are in {run_dir} and paid replies in the "
            f"cache: msgnav-replay eval {dataset} --resume {run_dir} continues it",
            err=True,
        )
        sys.exit(EXIT_BAD_INPUT)
    except VLMUnrecoverableError as error:
        click.echo(
            f"error: {error}; the run stopped, finished episodes are in {run_dir} and paid replies in the "
            f"cache: once fixed, msgnav-replay eval {dataset} --resume {run_dir}",
            err=True,
        )
        sys.exit(EXIT_BAD_INPUT)
    except CacheMissError as miss:
        click.echo(f"error: {miss}", err=True)
        if miss.nearest_diff:
            click.echo("the nearest recorded prompt, and what changed:", err=True)
            click.echo(miss.nearest_diff, err=True)
        sys.exit(EXIT_CACHE_MISS)
    except EpisodeFailure as error:
        click.echo(
            f"error: {error} (finished episodes are in {run_dir}; --resume {run_dir} retries it)", err=True
        )
        sys.exit(EXIT_EPISODES_FAILED)
    if dry_run:
        return
    if outcome.interrupted:
        click.echo(
            f"interrupted: finished episodes are in {outcome.run_dir}; "
            f"continue with: msgnav-replay eval {dataset} --resume {outcome.run_dir}",
            err=True,
        )
        sys.exit(EXIT_INTERRUPTED)
    if outcome.stopped:
        click.echo(
            f"stopped: {outcome.stopped}; finished episodes are in {outcome.run_dir}; continue with: "
            f"msgnav-replay eval {dataset} --resume {outcome.run_dir} --max-cost <more>",
            err=True,
        )
        sys.exit(EXIT_STOPPED)
    overall = outcome.summary["overall"]
    vlm = outcome.summary["vlm"]
    from ..eval import RunFolder, rooms_line, run_description

    manifest = RunFolder(outcome.run_dir).read_manifest()
    click.echo(f"run: {outcome.run_dir}")
    click.echo(
        f"SR {overall['sr']:.3f} (any-stop {overall['sr_any_stop']:.3f})  SPL {overall['spl']:.3f}  "
        f"subtasks {overall['subtasks']}  "
        f"VLM calls {vlm['calls']} (requests {vlm['requests']}, cache hits {vlm['cache_hits']})  "
        f"cost ${vlm['cost_usd']:.4f} (paid ${outcome.paid_usd:.4f})"
    )
    if overall.get("vlm_error_subtasks"):
        click.echo(
            f"  {overall['vlm_error_subtasks']} subtasks ended by a VLM error; SR without them "
            f"{overall['sr_without_vlm_errors'] or 0:.3f} "
            f"(--resume {outcome.run_dir} --retry errors re-asks them)"
        )
    for goal_type, figures in outcome.summary["by_goal_type"].items():
        click.echo(
            f"  {goal_type:<12} SR {figures['sr'] or 0:.3f}  SPL {figures['spl'] or 0:.3f}  "
            f"subtasks {figures['subtasks']}"
        )
    click.echo(rooms_line(manifest) or "rooms: not recorded")
    click.echo(f"report: {outcome.run_dir / 'report.html'}")
    click.echo(f"what SR is: {run_description(manifest)}")

    if outcome.skipped_episodes:
        click.echo(
            f"skipped episodes (a broken image; not in SR): {', '.join(outcome.skipped_episodes)}", err=True
        )
        for episode_id, problem in outcome.skipped_episodes.items():
            click.echo(f"  {episode_id}: {problem}", err=True)
    for epoch in across.get("epochs", []):
        figures = f"SR {epoch['sr']:.3f}  SPL {epoch['spl']:.3f}"
        agreeing = f"{epoch['episodes_agreeing']} episodes as epoch 0" if epoch["epoch"] else ""
        click.echo(f"  epoch {epoch['epoch']:<3} {figures}  {agreeing}  ({epoch['run_dir']})")
    for figure, statistics in across.get("across", {}).items():
        low, high = statistics["interval"]
        click.echo(
            f"  {figure.upper()} over {statistics['epochs']} epochs: mean {statistics['mean']:.3f}  "
            f"std {statistics['std']:.3f}  {statistics['confidence']:.0%} interval [{low:.3f}, {high:.3f}]"
        )
    if outcome.failed_episodes:
        click.echo(f"failed episodes: {', '.join(outcome.failed_episodes)}", err=True)
        for episode_id, error in first_errors(outcome.run_dir, outcome.failed_episodes).items():
            click.echo(f"  {episode_id}: {error}", err=True)
        click.echo(f"after fixing: msgnav-replay eval {dataset} --resume {outcome.run_dir}", err=True)
        sys.exit(EXIT_EPISODES_FAILED)


def check_templates(config) -> None:
    """``prompts check`` on the templates the run will use: warnings printed, an error raised as
    PromptError (exit 2 before any request)."""
    from ..questions import check_question_templates
    from ..templates import PromptError
    from ._prompts import print_template_problems

    problems = check_question_templates(config.prompts)
    if print_template_problems(problems):
        errors = sum(p.severity == "error" for p in problems)
        raise PromptError(f"{errors} template problem(s) above; no request was sent")


def first_errors(run_dir: Path, episode_ids: list[str]) -> dict[str, str]:
    """The first error of each of these episodes of a finished run (from its results)."""
    from ..eval import RunFolder

    errors: dict[str, str] = {}
    for result in RunFolder(run_dir).results():
        if result.episode_id in episode_ids and result.error and result.episode_id not in errors:
            errors[result.episode_id] = result.error
    return errors
