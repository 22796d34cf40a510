"""``msgnav-replay prompts``: the prompt engineer's commands.

``prompts check`` compiles and renders every question template (``--prompts DIR`` over the bundled ones)
against synthetic variables and, with ``--run``, the variables a run recorded, and reads each template's
output declaration: one line per problem with file and line, exit 2 on an error (``eval`` runs the same
check before its first request).

``prompts bench`` re-asks one template over the calls a run recorded and scores the answers against the
ground truth recorded beside them, without replaying navigation (``replay._bench``).

``prompts render`` is the view of one MSGNav question, with no model called.

The episode's recorded routes are replayed up to a station (earlier subtasks in full, the chosen subtask up to
and including the station): the station's views go into the scene graph (perception plugin from the config,
``gt`` by default) and the explored map. Then the chosen template is rendered exactly as the decision step
would send it: the text is printed, and the images (the JPEG bytes that would be sent, "Image i" =
``image_<i>.jpg``) are written to the output folder with the prompt text and its variables.

No model is called, so the decision memory is empty, and the inputs that a model's earlier answers would
give are taken from ground truth unless given: the focus step's related objects (``--related``; default:
the answer a perfect model would give, the target objects then their nearest neighbours) and the
verification candidate (``--candidate``; default: the first target object in the graph).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from ..contexts import context_path, read_context
from ..names import DEFAULT_PROTOCOL, QUESTION_TEMPLATES
from ._options import PROMPTS_OPTION, config_options


@click.group()
def prompts() -> None:
    """Check, show and benchmark what MSGNav sends to the VLM."""


RECORDED_PER_TEMPLATE = 20
"""``prompts check --run``: the recorded variable sets rendered per template (the first calls)."""


def print_template_problems(problems) -> bool:
    """One line per problem on stderr (errors first); True when there is an error."""
    ordered = sorted(problems, key=lambda p: (p.severity != "error", str(p.path), p.line))
    for problem in ordered:
        click.echo(problem.describe(), err=True)
    return any(p.severity == "error" for p in problems)


@prompts.command("check")
@PROMPTS_OPTION
@click.option(
    "--run",
    "run_dir",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="Also render against the variables this run recorded (decisions.jsonl).",
)
@config_options("reasoning.avu=false")
def check(
    prompts_dir: str | None,
    run_dir: str | None,
    protocol: str | None,
    config_file: str | None,
    overrides: tuple[str, ...],
):
    """Check every question template before any request: syntax, undefined variables, render errors and
    output declarations, with file and line. Exit 0 (warnings only) or 2."""
    from ..config import ConfigError, load_config
    from ..questions import check_question_templates
    from ..templates import PromptError

    try:
        config = load_config(config_file, overrides, protocol=protocol or DEFAULT_PROTOCOL)
        if prompts_dir is not None:
            config.prompts.templates_dir = prompts_dir
        recorded = _recorded_variables(Path(run_dir)) if run_dir else None
        problems = check_question_templates(config.prompts, recorded)
    except (ConfigError, PromptError) as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(2)
    if print_template_problems(problems):
        sys.exit(2)
    where = config.prompts.templates_dir or "the bundled templates"
    click.echo(f"{len(QUESTION_TEMPLATES)} templates checked ({where}): no error")


def _recorded_variables(run_dir: Path) -> dict[str, list[dict]]:
    """{template: the first RECORDED_PER_TEMPLATE recorded variable sets} from ``decisions.jsonl``
    (calls recorded without their variables are skipped)."""
    path = run_dir / "decisions.jsonl"
    if not path.is_file():
        raise click.ClickException(f"{path} not found (not a finished run folder?)")
    recorded: dict[str, list[dict]] = {}
    with path.open(encoding="utf-8") as lines:
        for number, line in enumerate(lines, start=1):
            try:
                call = json.loads(line)
            except json.JSONDecodeError as error:
                raise click.ClickException(f"{path}:{number}: not JSON ({error.msg})") from None
            kept = recorded.setdefault(call.get("template", ""), [])
            if len(kept) < RECORDED_PER_TEMPLATE and isinstance(
                variables := _call_variables(run_dir, call), dict
            ):
                kept.append(variables)
    return recorded


def _call_variables(run_dir: Path, call: dict) -> object:
    """A recorded call's variables: inline (runs recorded before), else from the run's
    ``contexts/SHA256.json.gz`` that its ``context_sha256`` names (None when neither holds them)."""
    if "variables" in call or not call.get("context_sha256"):
        return call.get("variables")
    path = context_path(run_dir, call["context_sha256"])
    try:
        return read_context(path)["variables"]
    except (OSError, EOFError, ValueError, KeyError) as error:
        raise click.ClickException(
            f"{path}: the context of a recorded call cannot be read ({error})"
        ) from None


@prompts.command("bench")
@click.argument("run_dir", metavar="RUN", type=click.Path(file_okay=False, exists=True))
@click.option("--template", type=click.Choice(QUESTION_TEMPLATES), required=True, help="The question.")
@PROMPTS_OPTION
@click.option("--model", default=None, help="Ask this model instead of the run's.")
@click.option("--api-base", default=None, help="Base URL of an OpenAI-compatible server for --model.")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Only the run's first N such calls.")
@click.option(
    "--concurrency", type=click.IntRange(min=1), default=4, show_default=True, help="Calls in flight at once."
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option(
    "--cache-dir",
    default=None,
    help="Reply-cache folder (default: the run's, else $MSGNAV_CACHE_DIR, else the per-user folder).",
)
def bench(
    run_dir: str,
    template: str,
    prompts_dir: str | None,
    model: str | None,
    api_base: str | None,
    limit: int | None,
    concurrency: int,
    as_json: bool,
    cache_dir: str | None,
) -> None:
    """Re-ask TEMPLATE over the calls RUN recorded (with --prompts' template, else the run's) and score
    the answers and the run's own against ground truth, paired per call. Exit 0, or 2 on bad input."""
    from ..config import ConfigError, config_from_dict
    from ..eval import RecordError, RunFolder
    from ..questions import check_question_templates
    from ..templates import PromptError

    try:
        manifest = RunFolder(run_dir).read_manifest()
        if "config" not in manifest:
            raise RecordError(Path(run_dir) / "manifest.json", "not a run folder (no config)")
        config = config_from_dict(manifest["config"])
        for value, section, key in (
            (prompts_dir, "prompts", "templates_dir"),
            (model, "vlm", "model"),
            (api_base, "vlm", "api_base"),
            (cache_dir, "vlm", "cache_dir"),
        ):
            if value is not None:
                setattr(getattr(config, section), key, value)
        if model is not None and api_base is None:
            config.vlm.api_base = None
        problems = check_question_templates(config.prompts, templates=(template,))
    except (ConfigError, PromptError, RecordError) as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(2)
    if print_template_problems(problems):
        sys.exit(2)
    from ..replay import EvalInputError, bench_template
    from ..vlm import VLMError

    try:
        result = bench_template(run_dir, template, config, limit=limit, concurrency=concurrency)
    except (EvalInputError, PromptError, RecordError) as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(2)
    except VLMError as error:
        click.echo(f"error: {error}", err=True)
        sys.exit(1)
    figures = result.to_json()
    if as_json:
        click.echo(json.dumps(figures, indent=2, sort_keys=True))
        return
    click.echo(_bench_table(figures))


def _bench_table(figures: dict) -> str:
    """The bench's figures as a two-column table and the paired line."""
    reference, bench = figures["reference"], figures["bench"]

    def cell(value) -> str:
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.4f}" if abs(value) < 1 else f"{value:.2f}"
        if isinstance(value, dict):
            return " ".join(f"{k} {v}" for k, v in value.items())
        return str(value)

    keys = [k for k in reference if k not in ("calls",)]
    lines = [
        f"{figures['template']} over {reference['calls']} recorded calls of {figures['run']} "
        f"(templates: {figures['templates_dir'] or 'bundled'}; model {figures['model']})",
        f"{'':<18}{'reference run':>26}{'this template':>26}",
        *(f"{k:<18}{cell(reference[k]):>26}{cell(bench[k]):>26}" for k in keys),
    ]
    paired = figures["paired"]
    if paired["delta"] is None:
        lines.append("paired: no call scored by both")
    else:
        low, high = paired["ci95"]
        lines.append(
            f"paired accuracy, this template - reference: {paired['delta']:+.4f} "
            f"(95% CI {low:+.4f} .. {high:+.4f}, bootstrap over {paired['episodes']} episodes; "
            f"{paired['calls']} calls, {paired['better']} better, {paired['worse']} worse)"
        )
    return "\n".join(lines)


@prompts.command()
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--episode", "episode_id", required=True, help="Episode id (episodes.jsonl).")
@click.option(
    "--subtask", "subtask_index", type=int, default=0, show_default=True, help="Subtask index (0-based)."
)
@click.option("--station", "station_id", type=int, required=True, help="A station on the subtask's route.")
@click.option(
    "--template",
    "template",
    type=click.Choice(QUESTION_TEMPLATES),
    required=True,
    help="The question to render.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    required=True,
    help="Folder for the images, prompt.txt and variables.json (created).",
)
@click.option(
    "--related",
    default=None,
    metavar="IDS",
    help="find_target: comma-separated object ids as the focus step's answer (default: ground truth).",
)
@click.option(
    "--candidate", type=int, default=None, help="verify: the candidate object id (default: ground truth)."
)
@PROMPTS_OPTION
@config_options("prompts.overlay_ids=true")
def render(
    dataset: str,
    episode_id: str,
    subtask_index: int,
    station_id: int,
    template: str,
    out_dir: str,
    related: str | None,
    candidate: int | None,
    protocol: str | None,
    prompts_dir: str | None,
    config_file: str | None,
    overrides: tuple[str, ...],
) -> None:
    """Render TEMPLATE for EPISODE's subtask at STATION of DATASET: print the text, write the images."""
    from ..config import ConfigError, load_config
    from ..dataset import DatasetError
    from ..perception import PerceptionError
    from ..replay import resolve_rooms
    from ..vlm import LocalProviderError, PromptError

    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = resolve_rooms(load_config(config_file, overrides, protocol=protocol or DEFAULT_PROTOCOL))
        if prompts_dir is not None:
            config.prompts.templates_dir = prompts_dir
        related_ids = _parse_ids(related) if related is not None else None
        replay = _replay_to_station(dataset, episode_id, subtask_index, station_id, config)
        prompt = _render(replay, template, related_ids, candidate)
    except (ConfigError, DatasetError, LocalProviderError, PerceptionError, PromptError) as error:
        raise click.ClickException(str(error)) from None
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    for position, image in enumerate(prompt.images, start=1):
        (folder / f"image_{position:02d}.jpg").write_bytes(image.jpeg)
    (folder / "prompt.txt").write_text(prompt.text, encoding="utf-8")
    manifest = {
        "template": prompt.template,
        "template_sha256": prompt.template_sha256,
        "episode": episode_id,
        "subtask": subtask_index,
        "station": station_id,
        "model_called": False,
        "rooms": config.perception.rooms,
        "images": [
            {"file": f"image_{i:02d}.jpg", "label": image.label, "sha256": image.sha256}
            for i, image in enumerate(prompt.images, start=1)
        ],
        "variables": prompt.context,
    }
    (folder / "variables.json").write_text(json.dumps(manifest, indent=2, sort_keys=True), encoding="utf-8")
    click.echo(prompt.text, nl=False)
    click.echo(
        f"\n[{len(prompt.images)} image(s) written to {folder}; template {prompt.template} "
        f"sha256 {prompt.template_sha256[:12]}; no model was called]",
        err=True,
    )


def _parse_ids(text: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise click.BadParameter(
            f"expected comma-separated integers, got '{text}'", param_hint="--related"
        ) from None


class _Replay:
    """The state a decision step would see at the station: the route rule replayed up to it."""

    def __init__(self, dataset, episode, subtask_index: int, station_id: int, config):
        from ..reasoning import MSGNavAgent
        from ..replay import ReplayWorld, episode_routes, resolve_admission
        from ..vlm import VLMClient

        config = resolve_admission(config, dataset.info)
        self.dataset, self.episode, self.config = dataset, episode, config
        self.subtask = episode.subtasks[subtask_index]
        self.scene = dataset.scene(episode.scene)
        self.world = ReplayWorld(self.scene, config)
        self.agent = MSGNavAgent(
            config,
            VLMClient(config.vlm, cache=None),
            self.world.builder,
            load_frame=self.world.load_frame,
            follows_frontiers=False,  # the recorded route, as route mode
        )
        self.station_id = station_id
        routes = episode_routes(episode)
        route = routes[subtask_index]
        if station_id not in route:
            raise click.ClickException(
                f"station {station_id} is not on the route of subtask {subtask_index} "
                f"of '{episode.episode_id}' ({' '.join(map(str, route))})"
            )
        self.route = route
        self.route_so_far = route[: route.index(station_id) + 1]
        self.current_frame_ids: list[int] = []
        for station in [s for r in routes[:subtask_index] for s in r] + self.route_so_far:
            self.current_frame_ids = self.world.observe(station)

    def recent_frame_ids(self) -> list[int]:
        from ..replay import views_of_last_stations

        return views_of_last_stations(self.scene, self.route_so_far, self.config.reasoning.verify_steps)

    def target_object_ids(self) -> list[int]:
        from ..replay import target_object_ids

        return target_object_ids(self.world.graph, self.scene.objects, self.subtask.target_ids)


def _replay_to_station(dataset_path: str, episode_id: str, subtask_index: int, station_id: int, config):
    from ..dataset import Dataset

    data = Dataset(dataset_path)
    episodes = {e.episode_id: e for e in data.episodes}
    if episode_id not in episodes:
        raise click.ClickException(
            f"{dataset_path}: no episode '{episode_id}' (known: {', '.join(sorted(episodes))})"
        )
    episode = episodes[episode_id]
    if not 0 <= subtask_index < len(episode.subtasks):
        raise click.ClickException(
            f"episode '{episode_id}' has subtasks 0..{len(episode.subtasks) - 1}, not {subtask_index}"
        )
    return _Replay(data, episode, subtask_index, station_id, config)


def _render(replay: _Replay, template: str, related_ids: list[int] | None, candidate: int | None):
    from msgnav_plugins.vlm.local_oracle import OracleProvider

    from ..reasoning import OracleTruth, QuestionContext, StepInputs, compress_graph, full_graph, key_subgraph
    from ..vlm import ProviderRequest

    agent, graph, config = replay.agent, replay.world.graph, replay.config
    goal = replay.subtask.goal
    goal_image = replay.dataset.load_goal_image(goal) if goal.type == "image" else None
    position = replay.scene.stations[replay.station_id].position
    targets = replay.target_object_ids()
    inputs = StepInputs(
        goal=goal,
        goal_image=goal_image,
        current_frame_ids=replay.current_frame_ids,
        recent_frame_ids=[],
        frontiers=replay.world.explored.frontiers(position, replay.world.frames_seen),
        step_index=len(replay.route_so_far) - 1,
        max_steps=None,  # route mode: the recorded route's length is not told
    )
    if template == "kss_select":
        return agent.kss_prompt(inputs)[0]
    if template == "find_target":
        if not config.kss.enabled:
            subgraph = full_graph(graph)
        else:
            if related_ids is None:
                variables = {"objects": compress_graph(graph), "top_k": config.kss.top_k}
                truth = OracleTruth(target_object_ids=tuple(targets), target_category=goal.category)
                answer = OracleProvider().complete(
                    [], ProviderRequest("kss_select", variables, QuestionContext(ground_truth=truth))
                )
                related_ids = [int(line) for line in answer.splitlines() if line.strip()]
            subgraph = key_subgraph(
                graph, related_ids, config.kss.max_images, self_edges=config.kss.self_edges
            )
        return agent.find_target_prompt(inputs, subgraph)[0]
    if template == "explore_frontier":
        rendered = agent.explore_prompt(inputs)
        if rendered is None:
            raise click.ClickException(
                f"no frontier with an image at station {replay.station_id} "
                f"({len(inputs.frontiers)} frontier(s))"
            )
        return rendered[0]
    if candidate is None:
        if not targets:
            raise click.ClickException("verify: no target object is in the graph yet; give --candidate ID")
        candidate = targets[0]
    if candidate not in graph.objects:
        raise click.ClickException(
            f"verify: object {candidate} is not in the graph (ids: "
            f"{', '.join(map(str, sorted(graph.objects)))})"
        )
    inputs = StepInputs(
        goal=goal,
        goal_image=goal_image,
        current_frame_ids=replay.current_frame_ids,
        recent_frame_ids=replay.recent_frame_ids(),
        frontiers=[],
        step_index=len(replay.route_so_far) - 1,
        max_steps=None,  # route mode: the recorded route's length is not told
    )
    return agent.verify_prompt(candidate, inputs)[0]
