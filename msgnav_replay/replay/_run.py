"""A whole evaluation run: episodes, many in flight at once, into a run folder.

Each episode is replayed independently (its own graph, explored map and agent), so results do not
depend on how many are in flight, on which worker or in which order (:mod:`._executors`: threads,
processes, a Ray cluster). Finished episodes are written atomically as they come, by the driver alone; a
killed run loses only the episodes in flight, and ``--resume`` replays just those, with the reply cache
making every call it had already paid for free. The run's request limits and its cost limit are shared by
every episode (:mod:`msgnav_replay.vlm`'s RequestLedger); a run stopped at its cost limit is resumed the
same way.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from tqdm import tqdm

from ..config import MSGNavConfig, ReplayMode, config_from_dict
from ..dataset import Dataset, DatasetError, Episode, check_replay_images, count_replay_images
from ..eval import EPOCH_FIGURES, EpisodeRecord, RunFolder, across_epochs, is_vlm_error, write_report
from ..perception import perception_source
from ..processes import available_cores, resolve_parallelism
from ..questions import check_question_templates
from ..templates import PromptError
from ..vlm import (
    DEFAULT_STOP_AFTER,
    UNRECOVERABLE_STREAK,
    CassetteError,
    LedgerStatus,
    ModelUnavailableError,
    RequestLimits,
    VLMUnrecoverableError,
    available_templates,
    call_price_usd,
    check_model,
    load_template_source,
    open_cassette,
    open_reply_cache,
    provider_info,
    resolve_cache_dir,
)
from ._agreement import agreeing_episodes, call_signatures, changed_templates, reference_problem
from ._episode_memo import code_digest
from ._estimate import RunEstimate, estimate_run
from ._executors import (
    Executor,
    LocalExecutor,
    longest_first,
    run_episodes,
    worker_slots,
)
from ._workers import RunSetup, SubtaskDone, long_lived_objects_frozen
from ._world import resolve_admission, resolve_rooms

logger = logging.getLogger(__name__)

ExecutorKind = Literal["local", "ray"]
RetryKind = Literal["errors", "invalid"]

TOOL_DISTRIBUTION = "msgnav-replay"
"""The installed distribution of this package: its metadata lists the packages a manifest records."""

_REQUIREMENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_OPTIONAL_MARKER = re.compile(r";.*\bextra\s*==")


class EvalInputError(ValueError):
    """Bad options or a dataset that does not fit them (exit code 2)."""


class TooManyInvalidAnswers(RuntimeError):
    """A template's answers mostly failed to parse (``vlm.max_invalid_rate``): the run stopped, resumable,
    the finished episodes and every paid reply kept (exit code 2)."""

    def __init__(self, template: str, invalid: int, calls: int, limit: float) -> None:
        super().__init__(
            f"template '{template}': {invalid} of {calls} answers stayed invalid after their repairs "
            f"({invalid / calls:.0%} > vlm.max_invalid_rate {limit:.0%}): does the template declare the "
            "format it asks for (msgnav-replay prompts check)?"
        )
        self.template, self.invalid, self.calls = template, invalid, calls


@dataclass
class InvalidAnswerGuard:
    """Per template, the calls of the finished episodes and those whose answer stayed invalid after its
    repairs (``DecisionRecord.valid`` false: the fallback decision was used)."""

    max_rate: float | None
    min_calls: int
    calls: dict[str, int] = field(default_factory=dict)
    invalid: dict[str, int] = field(default_factory=dict)

    def add(self, record: EpisodeRecord) -> None:
        """Count ``record``'s calls; raise once a template with ``min_calls`` calls has
        invalid / calls > ``max_rate``.

        Raises:
            TooManyInvalidAnswers: naming the template.
        """
        for decision in record.decisions:
            self.calls[decision.template] = self.calls.get(decision.template, 0) + 1
            self.invalid[decision.template] = self.invalid.get(decision.template, 0) + int(not decision.valid)
        if self.max_rate is None:
            return
        for template, calls in sorted(self.calls.items()):
            invalid = self.invalid[template]
            if calls >= self.min_calls and invalid / calls > self.max_rate:
                raise TooManyInvalidAnswers(template, invalid, calls, self.max_rate)


@dataclass(frozen=True, kw_only=True)
class EvalOptions:
    mode: ReplayMode = "route"
    """``route`` (open-loop, the recorded routes) or ``explore`` (closed-loop over the nav graph)."""
    limit: int | None = None
    """Evaluate only the first N episodes (after ``episode_ids``)."""
    episode_ids: tuple[str, ...] | None = None
    """Evaluate only these episodes."""
    concurrency: int | None = None
    """Episodes in progress at once (their VLM calls wait together); default ``workers``, else 1."""
    workers: int | None = None
    """Worker processes (Ray actors with ``executor="ray"``) sharing the episodes in progress; default
    min(concurrency, the cores this process may use), on Ray the cluster's CPUs."""
    executor: ExecutorKind = "local"
    """``local``: threads and processes of this machine; ``ray``: Ray actors on a cluster."""
    ray_address: str | None = None
    """The Ray cluster to join (``ray.init(address=...)``); None: ``RAY_ADDRESS``, else a local one."""
    limits: RequestLimits = field(default_factory=RequestLimits)
    """Requests and tokens per minute and the cost limit, over the whole run."""
    fail_fast: bool = False
    """Stop at the first failed subtask instead of recording it and going on."""
    progress: bool = True
    """Show a progress bar on stderr."""
    overwrite: bool = False
    """Replace a run folder that already holds a run (its cached replies stay in the cache)."""
    stop_after_errors: int = DEFAULT_STOP_AFTER
    """Stop the run after this many VLM requests in a row failed in a way retrying cannot mend
    (authentication, permission, unknown model, connection refused); ``--resume`` finishes it."""
    skip_broken: bool = False
    """Replay the episodes whose images are sound and record the others as skipped (outside SR), instead
    of refusing to start when an image is missing or broken."""
    estimate_from: str | None = None
    """A reference run folder the estimate before the run takes its calls, tokens and latency from
    (:mod:`._estimate`); None: the routes' stations."""
    dry_run: bool = False
    """Estimate, check and stop: nothing is asked or written."""
    retry: RetryKind | None = None
    """With ``resume``: replay only the episodes with calls that failed (``errors``: HTTP errors after
    retries) or whose replies failed to parse (``invalid``, those replies asked again, not read from the
    cache); every other call replays from the cache (:func:`retry_selection`)."""
    reference: str | None = None
    """A run folder an episode is read from where this run's answers agree with that run's, instead of
    replayed (:mod:`._agreement`): ``eval --reference RUN``, or epoch 0's folder for epoch k >= 1 of
    :func:`run_epochs`."""


@dataclass(frozen=True)
class RunOutcome:
    run_dir: Path
    summary: dict
    failed_episodes: list[str]
    interrupted: bool = False
    stopped: str | None = None
    """Why the run stopped before its end (the cost limit); ``--resume`` finishes it."""
    paid_usd: float = 0.0
    """What the run's requests cost so far, earlier invocations of a resumed run included."""
    skipped_episodes: dict[str, str] = field(default_factory=dict)
    """{episode_id: why} of the episodes not replayed for a broken image (``skip_broken``), not in SR."""
    estimate: RunEstimate | None = None
    """What the run was expected to ask and cost (``dry_run``: all it did)."""


def dataset_content_hash(root: Path) -> str:
    """sha256 over every file of the dataset: relative path, NUL, bytes, NUL, in sorted path order."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return digest.hexdigest()


def tool_revision() -> dict:
    """Git revision of the tool's checkout and whether it has uncommitted changes (None outside git)."""
    root = Path(__file__).resolve().parents[2]
    try:
        revision = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=10,
                check=True,
            ).stdout.strip()
            != ""
        )
        return {"revision": revision, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"revision": None, "dirty": None}


def recorded_packages(distribution: str = TOOL_DISTRIBUTION) -> list[str]:
    """The distributions whose versions the manifest records: the tool, every package of its
    ``install_requires`` and those of its optional extras that are installed, as its metadata lists them."""
    try:
        requirements = importlib.metadata.requires(distribution) or []
    except importlib.metadata.PackageNotFoundError:
        return [distribution]
    names = [distribution]
    for requirement in requirements:
        name = _REQUIREMENT_NAME.match(requirement).group(0)
        if _OPTIONAL_MARKER.search(requirement) and _installed_version(name) is None:
            continue
        names.append(name)
    return list(dict.fromkeys(names))


def template_hashes(config: MSGNavConfig) -> dict[str, str]:
    """Each template's sha256 in the run's template folders (``prompts.templates_dir`` over the bundled)."""
    return {
        name: load_template_source(name, config.prompts).sha256
        for name in available_templates(config.prompts)
    }


def package_versions() -> dict[str, str | None]:
    """Python's version and the installed version of each recorded package (None when it is missing)."""
    return {"python": sys.version.split()[0], **{n: _installed_version(n) for n in recorded_packages()}}


def _installed_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def select_episodes(dataset: Dataset, options: EvalOptions) -> list[Episode]:
    episodes = dataset.episodes
    if options.episode_ids:
        known = {e.episode_id for e in episodes}
        unknown = [e for e in options.episode_ids if e not in known]
        if unknown:
            raise EvalInputError(f"--episodes: unknown episode id(s) {', '.join(unknown)} in {dataset.root}")
        wanted = set(options.episode_ids)
        episodes = [e for e in episodes if e.episode_id in wanted]
    if options.limit is not None:
        episodes = episodes[: options.limit]
    return episodes


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def room_settings(config: MSGNavConfig, *, explicit: bool) -> dict:
    """The manifest's ``rooms``: where the resolved ``config`` takes rooms from, whether the config set it
    (else the model's default), and a warning when the dataset's rooms reach a model not given ground
    truth."""
    sees_ground_truth = provider_info(config.vlm.model).sees_ground_truth
    settings = {
        "source": config.perception.rooms,
        "explicit": explicit,
        "model_sees_ground_truth": sees_ground_truth,
    }
    if config.perception.rooms == "ground-truth" and not sees_ground_truth:
        settings["warning"] = (
            f"perception.rooms=ground-truth: the dataset's rooms reach {config.vlm.model}, a model not given "
            "ground truth (for analysis only: its figures are not MSGNav's)"
        )
    return settings


def build_manifest(
    dataset: Dataset,
    config: MSGNavConfig,
    options: EvalOptions,
    episodes: Sequence[Episode],
    command_line: Sequence[str],
    *,
    rooms_explicit: bool = False,
) -> dict:
    """The run's manifest; ``config`` is resolved (``resolve_rooms``), ``rooms_explicit`` says whether
    ``perception.rooms`` was set before it was."""
    return {
        "tool": "msgnav-replay",
        "command_line": list(command_line),
        "mode": options.mode,
        "config": config.to_dict(),
        "perception_plugin": dataclasses.asdict(perception_source(config.perception.plugin)),
        "rooms": room_settings(config, explicit=rooms_explicit),
        "dataset_name": dataset.info.name,
        "dataset_path": str(dataset.root.resolve()),
        "dataset_hash": dataset_content_hash(dataset.root),
        "success_distance": dataset.info.success_distance,
        "success_rule": config.scoring.success_rule,
        "protocol": config.protocol,
        "episode_ids": [e.episode_id for e in episodes],
        "template_hashes": template_hashes(config),
        "code_digest": code_digest(config.perception.plugin),
        "model": config.vlm.model,
        "api_base": config.vlm.api_base,
        "generation": {
            "temperature": config.vlm.temperature,
            "top_p": config.vlm.top_p,
            "max_tokens": config.vlm.max_tokens,
            "seed": config.vlm.seed,
        },
        "packages": package_versions(),
        "git": tool_revision(),
        "executor": options.executor,
        "concurrency": options.concurrency,
        "workers": options.workers,
        "limits": dataclasses.asdict(options.limits),
        "paid_usd": 0.0,
        "started_at": _now(),
        "ended_at": None,
        "status": "running",
    }


def check_before_run(
    dataset: Dataset,
    episodes: Sequence[Episode],
    config: MSGNavConfig,
    *,
    skip_broken: bool = False,
    checked: Callable[[int], object] | None = None,
    ask_model: bool = True,
) -> dict[str, str]:
    """What can be checked before anything is spent or written: every file the episodes reference exists
    (``Dataset.check_files_exist``), the question templates compile, render and declare a readable output
    (``questions.check_question_templates``), every image the episodes can read is sound by its header and
    structure (``dataset.check_replay_images``, as ``datasets validate --quick``; ``checked`` counts them),
    the model can be asked (``vlm.check_model``) and the reply cassette, if any, can be read.

    Returns:
        {episode_id: its first image problem} of the episodes to skip (only with ``skip_broken``).

    Raises:
        DatasetError: a table is missing, or (without ``skip_broken``) an image is missing or broken.
        EvalInputError: a template error (each named with file and line), the model cannot be asked
            (unknown provider, missing key, endpoint refused), or the cassette cannot be read.
    """
    dataset.check_files_exist(episodes)
    try:
        problems = check_question_templates(config.prompts)
    except PromptError as error:
        raise EvalInputError(str(error)) from None
    errors = [p.describe() for p in problems if p.severity == "error"]
    if errors:
        raise EvalInputError("; ".join(errors))
    broken = check_replay_images(dataset, episodes, checked=checked)
    if broken and not skip_broken:
        first = next(iter(broken.values()))[0]
        problems = len({id(problem) for found in broken.values() for problem in found})
        more = f" (and {problems - 1} more problems)" if problems > 1 else ""
        raise DatasetError(
            first.file,
            f"{first.message}{more}, in {len(broken)} episode(s): nothing was replayed; --skip-broken "
            "replays the others, msgnav-replay datasets validate lists every problem",
            row=first.row,
            field=first.field,
        )
    try:
        if ask_model:  # not for a dry run, which sends nothing, not even the model list
            check_model(config.vlm)
        open_cassette(config.vlm)
    except (ModelUnavailableError, CassetteError) as error:
        raise EvalInputError(str(error)) from None
    return {episode_id: str(found[0]) for episode_id, found in broken.items()}


def _progress_bar(options: EvalOptions, **settings) -> tqdm:
    """A bar on stderr (none with ``options.progress`` off) that fits the terminal."""
    return tqdm(disable=not options.progress, file=sys.stderr, dynamic_ncols=True, **settings)


def check_with_progress(
    dataset: Dataset, episodes: Sequence[Episode], config: MSGNavConfig, options: EvalOptions
) -> dict[str, str]:
    """:func:`check_before_run` under a ``checking images`` bar."""
    total = count_replay_images(dataset, episodes)
    with _progress_bar(options, total=total, desc="checking images", unit="image") as checking:
        return check_before_run(
            dataset,
            episodes,
            config,
            skip_broken=options.skip_broken,
            checked=checking.update,
            ask_model=not options.dry_run,
        )


def reference_settings(reference: RunFolder | None, manifest: dict) -> dict:
    """The workers' settings (:class:`RunSetup`) for reading episodes from the ``--reference`` run: its
    folder, the templates this run (its ``manifest``) changed and the epoch its replies were asked in.
    Empty without a reference, or when it was made otherwise than this run will be
    (:func:`reference_problem`), which is said as a warning: then every episode is replayed."""
    if reference is None:
        return {}
    theirs = reference.read_manifest()
    problem = reference_problem(theirs, manifest)
    if problem is not None:
        logger.warning("--reference %s: %s; every episode is replayed", reference.path, problem)
        return {}
    return {
        "reference_run": str(reference.path.resolve()),
        "reference_changed_templates": tuple(sorted(changed_templates(theirs, manifest))),
        "reference_epoch": int(theirs["config"]["vlm"].get("epoch") or 0),
    }


def run_evaluation(
    dataset_path: str | Path,
    run_dir: str | Path,
    config: MSGNavConfig,
    options: EvalOptions,
    *,
    command_line: Sequence[str] = (),
    resume: bool = False,
    announce: Callable[[RunEstimate], None] | None = None,
) -> RunOutcome:
    """Run (or, with ``resume``, finish) an evaluation and assemble its run folder and report.

    Nothing is written before :func:`check_before_run` passes; then ``announce`` gets the estimate of
    what the episodes still to replay will ask (:func:`estimate_run`), and ``options.dry_run`` ends there.

    Raises:
        VLMUnrecoverableError: ``options.stop_after_errors`` requests in a row failed unrecoverably; the
            finished episodes are kept (manifest status ``stopped``) for ``--resume``.
        TooManyInvalidAnswers: a template's answers mostly stayed invalid (``vlm.max_invalid_rate``);
            stopped and resumable in the same way.
    """
    dataset = Dataset(dataset_path)
    folder = RunFolder(run_dir)
    reask_keys: set[str] = set()
    reference_setup: dict = {}  # --reference is refused with --resume
    if options.retry is not None and not resume:
        raise EvalInputError("--retry re-asks calls of a run: give the run with --resume RUN")
    if options.reference is not None and resume:
        raise EvalInputError("--reference starts a run: a resumed run replays what is left in full")
    reference = RunFolder(options.reference) if options.reference is not None else None
    if reference is not None and not reference.manifest_path.is_file():
        raise EvalInputError(f"--reference: {reference.manifest_path} not found (not a run folder?)")
    if reference is not None and reference.path.resolve() == folder.path.resolve():
        raise EvalInputError(f"--reference {reference.path} is the run's own folder: give another run")
    if resume:
        manifest = folder.read_manifest()
        if not manifest:
            raise EvalInputError(f"--resume: {folder.manifest_path} not found (not a run folder?)")
        if manifest.get("dataset_hash") != dataset_content_hash(dataset.root):
            raise EvalInputError(
                f"--resume: {dataset.root} is not the dataset this run was made on "
                f"(content hash differs from {folder.manifest_path})"
            )
        config = resolve_rooms(config_from_dict(manifest["config"]))  # an older manifest records no rooms
        config = resolve_admission(config, dataset.info)
        options = dataclasses.replace(
            options, mode=manifest.get("mode", "route"), limit=None, episode_ids=None, overwrite=False
        )
        paid_before = float(manifest.get("paid_usd") or 0.0)
        check_options(config, options)
        known = {e.episode_id: e for e in dataset.episodes}
        episodes = [known[e] for e in manifest["episode_ids"]]
        check_with_progress(dataset, episodes, config, options)  # the same dataset (its hash) as before
        skipped = dict(manifest.get("skipped_episodes") or {})
        done = folder.completed_episodes(include_failed=False)
        if options.retry is not None:
            retried, reask_keys = retry_selection(folder.read_episodes(), options.retry)
            done = {e.episode_id for e in episodes} - retried
        pending = [e for e in episodes if e.episode_id not in done]
        estimate = estimate_before_run(dataset, pending, config, options)
        if announce is not None:
            announce(estimate)
        if options.dry_run:
            return RunOutcome(folder.path, {}, [], estimate=estimate)
        folder.clean_temp_files()
        folder.update_manifest({"status": "running", "resumed_at": _now()})
    else:
        if folder.manifest_path.exists() and not options.overwrite:
            raise EvalInputError(
                f"{folder.path} already holds a run: --resume {folder.path} finishes it, "
                "--overwrite replaces it"
            )
        if folder.manifest_path.exists() and folder.read_manifest().get("tool") != "msgnav-replay":
            raise EvalInputError(f"--overwrite: {folder.manifest_path} is not a msgnav-replay run manifest")
        episodes = select_episodes(dataset, options)
        if not episodes:
            raise EvalInputError(f"no episodes selected in {dataset.root}")
        check_options(config, options)
        skipped = check_with_progress(dataset, episodes, config, options)
        episodes = [e for e in episodes if e.episode_id not in skipped]
        if not episodes:
            raise EvalInputError(
                f"--skip-broken: every episode selected in {dataset.root} has a broken image"
            )
        rooms_explicit = config.perception.rooms is not None
        config = resolve_admission(resolve_rooms(config), dataset.info)
        estimate = estimate_before_run(dataset, episodes, config, options)
        if announce is not None:
            announce(estimate)
        if options.dry_run:
            return RunOutcome(folder.path, {}, [], estimate=estimate, skipped_episodes=skipped)
        manifest = build_manifest(
            dataset, config, options, episodes, command_line, rooms_explicit=rooms_explicit
        ) | {"skipped_episodes": skipped}
        reference_setup = reference_settings(reference, manifest)
        manifest["reference_run"] = reference_setup.get("reference_run")
        if folder.manifest_path.exists():
            shutil.rmtree(folder.path)
        folder.path.mkdir(parents=True, exist_ok=True)
        folder.write_manifest(manifest)
        paid_before = 0.0
        done = set()

    UNRECOVERABLE_STREAK.reset()  # a new run's failures count from 0 (worker processes start at 0)
    pending = longest_first([e for e in episodes if e.episode_id not in done], options.mode)
    total_subtasks = sum(len(e.subtasks) for e in episodes)
    progress = _progress_bar(options, total=total_subtasks, desc="subtasks", unit="subtask")
    progress.update(sum(len(e.subtasks) for e in episodes if e.episode_id in done))
    tally = _Tally(len(episodes), len(episodes) - len(pending))
    setup = RunSetup(
        dataset_root=str(dataset.root.resolve()),
        config=worker_config(config),
        mode=options.mode,
        run_dir=str(folder.path.resolve()),
        fail_fast=options.fail_fast,
        stop_after_errors=options.stop_after_errors,
        dataset_hash=folder.read_manifest()["dataset_hash"],
        reask_keys=tuple(sorted(reask_keys)),
        template_hashes=template_hashes(config),
        packages=package_versions(),
        **reference_setup,
    )
    status = LedgerStatus(paid_usd=paid_before, in_flight=0, requests=0, stopped=None)
    guard = InvalidAnswerGuard(config.vlm.max_invalid_rate, config.vlm.invalid_rate_min_calls)

    def subtask_done(done: SubtaskDone) -> None:
        tally.add_subtask(done)
        progress.update(1)

    def finished(record: EpisodeRecord) -> None:
        folder.write_episode(record)
        progress.update(tally.add(record))
        folder.update_manifest({"paid_usd": executor.ledger_status().paid_usd})
        guard.add(record)

    def tick() -> None:
        nonlocal status
        status = executor.ledger_status()
        progress.set_postfix_str(tally.describe(status), refresh=True)

    interrupted, stopped = False, None
    try:
        with long_lived_objects_frozen(), open_executor(options, setup, paid_usd=paid_before) as executor:
            folder.update_manifest(
                {
                    "executor": options.executor,
                    "concurrency": sum(executor.slots),
                    "workers": len(executor.slots),
                    "limits": dataclasses.asdict(options.limits),
                }
            )
            try:
                stopped = run_episodes(
                    executor, [e.episode_id for e in pending], finished, tick, subtask_done
                )
            finally:
                tick()
                executor.stop("the run ended")
    except KeyboardInterrupt:
        interrupted = True
    except (VLMUnrecoverableError, TooManyInvalidAnswers) as error:  # stop, resumable
        folder.update_manifest(
            {"status": "stopped", "ended_at": _now(), "paid_usd": status.paid_usd, "stop_reason": str(error)}
        )
        progress.close()
        raise
    except Exception:
        folder.update_manifest({"status": "failed", "ended_at": _now(), "paid_usd": status.paid_usd})
        progress.close()
        raise
    progress.close()
    if interrupted or stopped:
        state = "interrupted" if interrupted else "stopped"
        folder.update_manifest(
            {"status": state, "ended_at": _now(), "paid_usd": status.paid_usd}
            | ({"stop_reason": stopped} if stopped else {})
        )
        return RunOutcome(
            folder.path,
            {},
            [],
            interrupted=interrupted,
            stopped=stopped,
            paid_usd=status.paid_usd,
            estimate=estimate,
        )
    summary = folder.finalize()
    failed = list(summary.get("failed_episodes", []))
    folder.update_manifest(
        {"status": "done" if not failed else "failed", "ended_at": _now(), "paid_usd": status.paid_usd}
    )
    write_report(folder.path)
    return RunOutcome(
        folder.path, summary, failed, paid_usd=status.paid_usd, estimate=estimate, skipped_episodes=skipped
    )


EPOCHS_FILE = "epochs.json"


def epoch_folder(run_dir: Path, epoch: int) -> Path:
    """Where epoch ``epoch`` of ``eval --epochs`` goes: epoch 0 in the run folder itself, epoch k >= 1 in
    its ``epochs/k``."""
    return run_dir if epoch == 0 else run_dir / "epochs" / str(epoch)


def run_epochs(
    dataset_path: str | Path,
    run_dir: str | Path,
    config: MSGNavConfig,
    options: EvalOptions,
    epochs: int,
    **run_arguments,
) -> tuple[list[RunOutcome], dict]:
    """``epochs`` runs of the evaluation, epoch k with ``vlm.epoch = k`` (its own replies: the epoch is in
    the cache key from 1 on), each a complete run folder (:func:`epoch_folder`), then ``epochs.json`` in
    ``run_dir``: per epoch its overall figures, and across epochs each of :data:`EPOCH_FIGURES`'s mean,
    standard deviation and interval (``eval.across_epochs``), and how many episodes agree with epoch 0's
    call for call (:func:`agreeing_episodes`). An episode of epoch k >= 1 whose answers all agree with
    epoch 0's is read from epoch 0's record, not replayed (:mod:`._agreement`). A stopped or
    interrupted epoch ends the loop."""
    outcomes = []
    first = epoch_folder(Path(run_dir), 0).resolve()
    for epoch in range(epochs):
        epoch_config = config_from_dict(config.to_dict())
        epoch_config.vlm.epoch = epoch
        epoch_options = dataclasses.replace(options, reference=str(first) if epoch else options.reference)
        outcome = run_evaluation(
            dataset_path, epoch_folder(Path(run_dir), epoch), epoch_config, epoch_options, **run_arguments
        )
        outcomes.append(outcome)
        if outcome.interrupted or outcome.stopped or options.dry_run:
            return outcomes, {}
    reference = call_signatures(RunFolder(first))
    per_epoch = [
        {
            "epoch": k,
            "run_dir": str(o.run_dir),
            "episodes_agreeing": agreeing_episodes(reference, RunFolder(o.run_dir)) if k else len(reference),
            **{f: o.summary["overall"][f] for f in EPOCH_FIGURES},
        }
        for k, o in enumerate(outcomes)
    ]
    report = {
        "epochs": per_epoch,
        "across": {f: across_epochs([e[f] for e in per_epoch]) for f in EPOCH_FIGURES},
    }
    (Path(run_dir) / EPOCHS_FILE).write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    return outcomes, report


def retry_selection(records: Sequence[EpisodeRecord], kind: RetryKind) -> tuple[set[str], set[str]]:
    """The episodes ``--retry kind`` replays and the reply-cache keys it asks again: ``errors``, the episodes
    with a subtask ended by a VLM request that failed after its retries (never cached, so nothing to skip);
    ``invalid``, the episodes with a call whose replies all failed to parse (its fallback was used, not a
    refusal), and those replies' keys."""
    if kind == "errors":
        return {r.episode_id for r in records if any(is_vlm_error(s) for s in r.results)}, set()
    invalid = [
        d for r in records for d in r.decisions if not d.valid and d.raw_reply is not None and d.cache_keys
    ]
    return {d.episode_id for d in invalid}, {key for d in invalid for key in d.cache_keys}


def estimate_before_run(
    dataset: Dataset, episodes: Sequence[Episode], config: MSGNavConfig, options: EvalOptions
) -> RunEstimate:
    """:func:`estimate_run` for ``episodes`` at the run's concurrency and rpm, against its cache.

    Raises:
        EvalInputError: ``options.estimate_from`` is not a run folder with recorded calls.
    """
    reference = None
    if options.estimate_from is not None:
        reference = RunFolder(options.estimate_from)
        if not reference.decisions():
            raise EvalInputError(
                f"--estimate-from: {reference.path} has no recorded VLM calls (decisions.jsonl or episodes/)"
            )
    concurrency = options.concurrency or options.workers or 1
    with_cache = open_reply_cache(config.vlm)
    try:
        return estimate_run(
            dataset,
            episodes,
            config,
            concurrency=concurrency,
            rpm=options.limits.rpm,
            reference=reference,
            cache=with_cache,
        )
    finally:
        if with_cache is not None:
            with_cache.close()


def check_options(config: MSGNavConfig, options: EvalOptions) -> None:
    """What can be known wrong before a run starts: a cost limit for a model litellm has no price for (a
    local provider costs nothing), a cassette with a cache policy that reads none, Ray asked for but not
    installed, more workers than episodes in flight.

    Raises:
        EvalInputError: naming the option.
    """
    model = config.vlm.model
    if (config.vlm.price_in_per_mtok is None) != (config.vlm.price_out_per_mtok is None):
        raise EvalInputError("--price-in and --price-out go together: give both (USD per million tokens)")
    if (
        options.limits.max_cost_usd is not None
        and not provider_info(model).local
        and call_price_usd(config.vlm, 1, 1) is None
    ):
        raise EvalInputError(
            f"--max-cost: litellm's cost map has no price for model '{model}': its spending cannot be known; "
            "give its prices with --price-in and --price-out (USD per million tokens)"
        )
    if config.vlm.cache_file and config.vlm.cache_policy in ("off", "refresh"):
        raise EvalInputError(
            f"--cache-file: a cassette is read in front of the cache, which policy "
            f"'{config.vlm.cache_policy}' does not read: use read-only or read-write"
        )
    if options.executor == "ray" and importlib.util.find_spec("ray") is None:
        raise EvalInputError("--executor ray needs Ray, which is not installed: pip install -e '.[ray]'")
    try:
        resolve_parallelism(options.concurrency, options.workers, cores=1)
    except ValueError as error:
        raise EvalInputError(str(error)) from None


def worker_config(config: MSGNavConfig) -> dict:
    """The configuration the workers get: the reply cache folder and cassette resolved here, to absolute
    paths (a worker process or a cluster node does not share this process's working folder or
    environment)."""
    resolved = config_from_dict(config.to_dict())
    resolved.vlm.cache_dir = str(resolve_cache_dir(config.vlm.cache_dir).resolve())
    if config.vlm.cache_file:
        resolved.vlm.cache_file = str(Path(config.vlm.cache_file).resolve())
    return resolved.to_dict()


def open_executor(options: EvalOptions, setup: RunSetup, *, paid_usd: float) -> Executor:
    """The executor ``options`` ask for (checked by ``check_options``): Ray actors, else this process and
    worker processes."""
    if options.executor == "ray":
        from ._ray import RayExecutor

        return RayExecutor(
            setup,
            concurrency=options.concurrency,
            workers=options.workers,
            limits=options.limits,
            paid_usd=paid_usd,
            address=options.ray_address,
        )
    concurrency, workers = resolve_parallelism(options.concurrency, options.workers, available_cores())
    return LocalExecutor(setup, worker_slots(concurrency, workers), options.limits, paid_usd=paid_usd)


class _Tally:
    """Running figures for the progress bar: episodes done, SR so far (over the subtasks finished, episodes
    in progress included), VLM calls, cache hits, spend."""

    def __init__(self, episodes_total: int, episodes_done: int) -> None:
        self.episodes_total, self.episodes_done = episodes_total, episodes_done
        self.subtasks = self.successes = self.calls = self.hits = 0
        self.cost = 0.0
        self._counted: dict[str, int] = {}
        """Subtasks of episodes in progress counted already (``add_subtask``)."""

    def add_subtask(self, done: SubtaskDone) -> None:
        self._counted[done.episode_id] = self._counted.get(done.episode_id, 0) + 1
        self.subtasks += 1
        self.successes += int(done.success)

    def add(self, record: EpisodeRecord) -> int:
        """Count a finished episode; returns how many of its subtasks ``add_subtask`` had not counted."""
        self.episodes_done += 1
        counted = self._counted.pop(record.episode_id, 0)
        for result in record.results[counted:]:
            self.subtasks += 1
            self.successes += int(result.success)
        for result in record.results:
            self.calls += result.vlm_calls
            self.hits += result.cache_hits
            self.cost += result.cost_usd
        return len(record.results) - counted

    def describe(self, status: LedgerStatus) -> str:
        """``cost``: the price of the finished episodes' replies (cached or not); ``paid``: what the requests
        sent so far cost, live (episodes in flight included)."""
        sr = self.successes / self.subtasks if self.subtasks else 0.0
        return (
            f"episodes {self.episodes_done}/{self.episodes_total} SR {sr:.2f} calls {self.calls} "
            f"hits {self.hits} cost ${self.cost:.4f} paid ${status.paid_usd:.4f}"
        )
