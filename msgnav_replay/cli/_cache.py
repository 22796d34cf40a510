"""``msgnav-replay cache stats|clear|prune|export``: inspect and manage the VLM reply cache.

The folder is ``--cache-dir``, else $MSGNAV_CACHE_DIR, else the per-user cache folder
(``~/.cache/msgnav-replay`` on Linux): the same whichever folder a command runs from.
``prune`` removes entries by age (``--older-than DAYS``), template and/or model (all given filters must
match), never those a run folder's calls used (``--keep-run RUN``, alone: everything else); ``clear``
removes everything; ``export RUN FILE`` writes the replies a run used as a cassette (``vlm._cassette``), the
text file ``eval --cache-file`` reads. The replay cache (per-frame work, ``replay/`` in the same folder) is
shown by ``stats``, pruned by ``prune --replay`` (by age, or all of it) and emptied by ``clear`` too.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import asdict

import click

SECONDS_PER_DAY = 86400.0

cache_dir_option = click.option(
    "--cache-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Cache folder (default: $MSGNAV_CACHE_DIR, else the per-user cache folder, ~/.cache/msgnav-replay).",
)


def _open(cache_dir: str | None):
    from ..config import VLMConfig
    from ..vlm import cache_dir_origin, open_reply_cache

    directory, origin = cache_dir_origin(cache_dir)
    if not directory.is_dir():
        raise click.ClickException(f"no VLM cache at {directory} ({origin}): nothing cached there yet")
    return open_reply_cache(VLMConfig(cache_dir=cache_dir, cache_policy="read-write"))


def _when(timestamp: float | None) -> str:
    if timestamp is None:
        return "-"
    return dt.datetime.fromtimestamp(timestamp, tz=dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


@click.group()
def cache() -> None:
    """Inspect and manage the VLM reply cache."""


@cache.command()
@cache_dir_option
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as JSON.")
def stats(cache_dir: str | None, as_json: bool) -> None:
    """Where the cache is, and the entries, size, tokens and cost of its replies per template and model."""
    from ..vlm import cache_dir_origin

    with _open(cache_dir) as reply_cache:
        summary = reply_cache.stats()
    replay = _replay_stats(cache_dir)
    if as_json:
        click.echo(json.dumps({**asdict(summary), "replay": replay}, indent=2, sort_keys=True))
        return
    click.echo(f"cache       {summary.directory}  ({cache_dir_origin(cache_dir)[1]})")
    click.echo(f"entries     {summary.entries}  ({summary.size_bytes / 1e6:.2f} MB)")
    click.echo(f"tokens      {summary.tokens_in} in, {summary.tokens_out} out")
    click.echo(f"cost        ${summary.cost_usd:.4f} when first asked")
    click.echo(f"oldest      {_when(summary.oldest)}")
    click.echo(f"newest      {_when(summary.newest)}")
    if summary.unreadable:
        click.echo(f"unreadable  {summary.unreadable}")
    for title, counts in (("template", summary.by_template), ("model", summary.by_model)):
        for name, count in counts.items():
            click.echo(f"{title:<11} {name}: {count}")
    click.echo(f"replay      {replay['entries']} frame entries  ({replay['size_bytes'] / 1e6:.2f} MB)")


def _replay_cache(cache_dir: str | None):
    """The replay cache beside the reply cache in ``cache_dir`` (see ``_open`` for the folder)."""
    from ..replay import ReplayCache, replay_cache_folder
    from ..vlm import cache_dir_origin

    return ReplayCache(replay_cache_folder(cache_dir_origin(cache_dir)[0]))


def _replay_stats(cache_dir: str | None) -> dict:
    replay_cache = _replay_cache(cache_dir)
    try:
        return asdict(replay_cache.stats())
    finally:
        replay_cache.close()


@cache.command()
@cache_dir_option
@click.option("--yes", is_flag=True, help="Do not ask for confirmation.")
def clear(cache_dir: str | None, yes: bool) -> None:
    """Remove every cached reply."""
    with _open(cache_dir) as reply_cache:
        if not yes:
            click.confirm(f"Remove every entry of {reply_cache.directory}?", abort=True)
        removed = reply_cache.clear()
    replay_cache = _replay_cache(cache_dir)
    replay_removed = replay_cache.prune()
    replay_cache.close()
    click.echo(f"removed {removed} entries and {replay_removed} replay entries")


@cache.command()
@cache_dir_option
@click.option("--older-than", type=click.FloatRange(min=0), metavar="DAYS", help="Entries older than DAYS.")
@click.option("--template", default=None, help="Entries of this template (e.g. find_target).")
@click.option("--model", default=None, help="Entries of this model id.")
@click.option(
    "--keep-run",
    "keep_runs",
    multiple=True,
    type=click.Path(exists=True, file_okay=False),
    help="Keep every entry this run folder's calls used (repeatable; alone: remove all others).",
)
@click.option(
    "--replay",
    is_flag=True,
    help="Prune the replay cache (per-frame work) instead: entries stored more than --older-than DAYS ago, "
    "or all of them.",
)
def prune(
    cache_dir: str | None,
    older_than: float | None,
    template: str | None,
    model: str | None,
    keep_runs: tuple[str, ...],
    replay: bool,
) -> None:
    """Remove the entries matching every given filter (at least one filter or --keep-run is needed)."""
    if replay:
        if template is not None or model is not None or keep_runs:
            raise click.UsageError("--replay takes only --older-than (its entries have no template or model)")
        replay_cache = _replay_cache(cache_dir)
        older_than_s = None if older_than is None else older_than * SECONDS_PER_DAY
        removed = replay_cache.prune(older_than_s=older_than_s)
        replay_cache.close()
        click.echo(f"removed {removed} replay entries")
        return
    if older_than is None and template is None and model is None and not keep_runs:
        raise click.UsageError("give at least one of --older-than, --template, --model, --keep-run")
    keep = _run_cache_keys(keep_runs) if keep_runs else None
    older_than_s = None if older_than is None else older_than * SECONDS_PER_DAY
    with _open(cache_dir) as reply_cache:
        removed = reply_cache.prune(older_than_s=older_than_s, template=template, model=model, keep_keys=keep)
    kept = f", kept the {len(keep)} entries of {len(keep_runs)} run(s)" if keep is not None else ""
    click.echo(f"removed {removed} entries{kept}")


def _run_cache_keys(runs: tuple[str, ...]) -> set[str]:
    """Reply-cache keys recorded in the decisions of each run folder (finished or interrupted)."""
    keys: set[str] = set()
    for run in runs:
        decisions = _decisions(run)
        if not decisions:
            raise click.ClickException(f"{run}: no recorded VLM calls (decisions.jsonl or episodes/)")
        if any(decision.raw_reply is not None and not decision.cache_keys for decision in decisions):
            raise click.ClickException(
                f"{run}: its decisions carry no cache_keys (recorded by an older version); "
                "re-run it against this cache (--resume or a new --out) to record them"
            )
        keys.update(key for decision in decisions for key in decision.cache_keys)
    return keys


class _BadInput(click.ClickException):
    exit_code = 2


@cache.command()
@cache_dir_option
@click.argument("run", type=click.Path(exists=True, file_okay=False))
@click.argument("file", type=click.Path(dir_okay=False))
def export(cache_dir: str | None, run: str, file: str) -> None:
    """Write the replies RUN used to FILE, a cassette: JSON lines, one reply a line in call order (gzip
    when FILE ends in .gz), for eval --cache-file. Exit 2 when a reply is not in the cache any more."""
    from ..vlm import CassetteEntry, write_cassette

    _run_cache_keys((run,))  # checks that the run recorded its calls' keys
    entries = []
    with _open(cache_dir) as reply_cache:
        for decision in _decisions(run):
            for repair, key in enumerate(decision.cache_keys):
                reply = reply_cache.lookup(key, template=decision.template)
                if reply is None:
                    raise _BadInput(
                        f"{run}: the reply of {decision.template} at episode {decision.episode_id}, station "
                        f"{decision.station_id} (key {key}) is not in {reply_cache.directory} any more"
                    )
                entries.append(
                    CassetteEntry(
                        key=key,
                        episode_id=decision.episode_id,
                        subtask_index=decision.subtask_index,
                        step=decision.step,
                        station_id=decision.station_id,
                        template=decision.template,
                        repair=repair,
                        prompt=decision.text,
                        reply=reply,
                    )
                )
    written = write_cassette(file, entries)
    click.echo(f"wrote {written} replies of {run} to {file}")


def _decisions(run: str):
    from ..eval import RecordError, RunFolder

    try:
        return RunFolder(run).decisions()
    except RecordError as error:
        raise click.ClickException(str(error)) from None
