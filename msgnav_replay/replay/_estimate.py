"""What a run will ask and cost before it asks anything (``eval --dry-run``, and a line before every run).

Calls per template come from a reference run when one is given (``--estimate-from RUN``): its calls, tokens
and latency per template, scaled by subtasks (``calls_t = reference_calls_t * subtasks / reference_subtasks``,
tokens likewise). Without one they come from the routes' stations (:func:`station_calls`): one decision
step per station of a route, until the target is likely in sight or to its end, each step asking
``kss_select`` (KSS on) and ``find_target``, each but the last ``explore_frontier``, and each subtask one
``verify`` (verification on); explore mode is estimated on the same routes, the way its agent is likely
to go. Their tokens are then a rough figure: the template's text and its images (the current views, a
frontier's images, an image goal's picture) at the price litellm's counter gives an image of
``prompts.image_size``, plus
:data:`REPLY_TOKENS` out; the graph's text and key images are not known before the replay.

Replies already cached: of the reference run's replies, those the cache (and cassette) hold now; without a
reference they cannot be known before the prompts are rendered. Cost: tokens at ``vlm.price_in_per_mtok`` /
``vlm.price_out_per_mtok`` (USD per million tokens) when given, else at litellm's prices; a local provider
costs nothing; a model with neither is unpriced. Time: the requests still to send at the given concurrency
and rpm, ``max(requests * latency / concurrency, 60 * requests / rpm)``, the latency the reference run's
requests took, else :data:`ASSUMED_LATENCY_S` for a remote model (a local provider's is not known without a
reference: only the rpm bound).
"""

from __future__ import annotations

import base64
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import MSGNavConfig
from ..dataset import Dataset, Episode, Scene
from ..eval import DecisionRecord, RunFolder
from ..vlm import ReplyCache, call_price_usd, load_template_source, model_prompt_tokens, provider_info
from ._route import episode_routes

REPLY_TOKENS = 10
"""Tokens out of a reply without a reference run: the templates ask for a one-line answer."""
ASSUMED_LATENCY_S = 2.0
"""Seconds a request takes without a reference run to measure it on."""
TEMPLATE_ORDER = ("kss_select", "find_target", "verify", "explore_frontier")
TEMPLATE_COMMENT = re.compile(r"\{#.*?#\}", re.S)
SIGHT_RADIUS_M = 3.0
"""A station this near a goal viewpoint (m) likely shows the target (views are integrated to 5 m)."""


@dataclass(frozen=True)
class TemplateEstimate:
    template: str
    calls: float
    tokens_in: float
    tokens_out: float


@dataclass(frozen=True)
class RunEstimate:
    subtasks: int
    source: str
    """Where the calls come from: ``reference run <folder>`` or ``the routes' stations``."""
    templates: list[TemplateEstimate]
    cached: int | None
    """Replies of the reference run the cache holds now (None: no reference run)."""
    reference_replies: int | None
    cost_usd: float | None
    """What the requests still to send cost; None: the model has no price (litellm's or given)."""
    price_source: str
    requests: float
    """Requests still to send: the calls, less the cached replies scaled to this run."""
    time_s: float
    latency_s: float
    latency_source: str
    concurrency: int
    rpm: int | None

    @property
    def calls(self) -> float:
        return sum(t.calls for t in self.templates)

    @property
    def tokens_in(self) -> float:
        return sum(t.tokens_in for t in self.templates)

    @property
    def tokens_out(self) -> float:
        return sum(t.tokens_out for t in self.templates)

    def line(self) -> str:
        """One line: what :func:`estimate_run` expects."""
        cached = "cached unknown" if self.cached is None else f"{self.cached}/{self.reference_replies} cached"
        cost = "unpriced (--price-in/--price-out)"
        if self.cost_usd is not None:
            cost = f"${self.cost_usd:.4f} to pay"
        return (
            f"estimate ({self.source}): {self.subtasks} subtasks, ~{self.calls:.0f} VLM calls, "
            f"~{self.tokens_in:.0f} tokens in, ~{self.tokens_out:.0f} out, {cached}, "
            f"~{self.requests:.0f} requests, {cost} ({self.price_source}), ~{format_duration(self.time_s)} "
            f"at {self.concurrency} in flight{'' if self.rpm is None else f', {self.rpm} rpm'}"
        )

    def table(self) -> list[str]:
        """The line, then one line per template."""
        rows = [self.line()]
        for t in self.templates:
            rows.append(
                f"  {t.template:<17} ~{t.calls:.0f} calls  ~{t.tokens_in:.0f} in  ~{t.tokens_out:.0f} out"
            )
        rows.append(f"  latency {self.latency_s:.3f} s a request ({self.latency_source})")
        return rows


def format_duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def estimated_cost(config: MSGNavConfig, tokens_in: float, tokens_out: float) -> tuple[float | None, str]:
    """The cost of these tokens and where its price came from (module docstring)."""
    vlm = config.vlm
    if provider_info(vlm.model).local:
        return 0.0, "a local provider"
    cost = call_price_usd(vlm, round(tokens_in), round(tokens_out))
    if vlm.price_in_per_mtok is not None and vlm.price_out_per_mtok is not None:
        return cost, "at --price-in/--price-out"
    return cost, "at litellm's prices" if cost is not None else "no price"


def steps_until_in_sight(episode: Episode, scene: Scene) -> list[int]:
    """Decision steps per subtask of ``episode`` if each target is found where it first comes in sight: the
    stations of its route up to the first one within :data:`SIGHT_RADIUS_M` of a goal viewpoint (the whole
    route if none is), or 1 when a station the episode visited before (lifelong: its graph keeps what it
    saw) is that near."""
    steps, visited = [], []
    for subtask, route in zip(episode.subtasks, episode_routes(episode), strict=True):
        goals = np.asarray(subtask.viewpoints, dtype=np.float64).reshape(-1, 3)

        def in_sight(station: int, goals: np.ndarray = goals) -> bool:
            position = np.asarray(scene.stations[station].position, dtype=np.float64)
            nearest = float(np.linalg.norm(goals - position, axis=1).min()) if len(goals) else np.inf
            return nearest <= SIGHT_RADIUS_M

        if any(in_sight(station) for station in visited):
            steps.append(1)
        else:
            steps.append(next((i + 1 for i, station in enumerate(route) if in_sight(station)), len(route)))
        visited.extend(route[: steps[-1]])
    return steps


def calls_for_steps(steps: Sequence[int], config: MSGNavConfig) -> dict[str, float]:
    """Calls per template of subtasks of ``steps`` decision steps each (module docstring)."""
    calls = {"find_target": float(sum(steps)), "explore_frontier": float(sum(n - 1 for n in steps))}
    if config.kss.enabled:
        calls["kss_select"] = float(sum(steps))
    if config.reasoning.verify:
        calls["verify"] = float(len(steps))
    return calls


def station_calls(dataset: Dataset, episodes: Sequence[Episode], config: MSGNavConfig) -> dict[str, float]:
    """Calls per template from the routes' stations: ``sqrt(fewest * most)``, between the calls if every
    target is found where it first comes in sight (:func:`steps_until_in_sight`) and if every route is
    walked in full, as a model that misses its targets walks them; how well a model finds its targets is
    not known before it is asked, and the geometric mean is within sqrt(most / fewest) of either."""
    fewest = [n for e in episodes for n in steps_until_in_sight(e, dataset.scene(e.scene))]
    most = [len(route) for episode in episodes for route in episode_routes(episode)]
    low, high = calls_for_steps(fewest, config), calls_for_steps(most, config)
    return {template: math.sqrt(low[template] * high[template]) for template in low}


def station_tokens_in(template: str, images: float, config: MSGNavConfig) -> float:
    """Prompt tokens of a call without a reference: the template's text and ``images`` images."""
    text = TEMPLATE_COMMENT.sub("", load_template_source(template, config.prompts).source)
    size = config.prompts.image_size
    ok, jpeg = cv2.imencode(".jpg", np.zeros((size, size, 3), np.uint8))
    url = "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode("ascii")
    model = config.vlm.model
    text_part = {"type": "text", "text": text}
    image_part = {"type": "image_url", "image_url": {"url": url}}
    text_tokens = model_prompt_tokens(model, [{"role": "user", "content": [text_part]}])
    image_tokens = (
        model_prompt_tokens(model, [{"role": "user", "content": [text_part, image_part]}]) - text_tokens
    )
    return text_tokens + images * image_tokens


def images_per_call(template: str, episodes: Sequence[Episode], config: MSGNavConfig) -> float:
    """Images of a call without a reference: the image goal's picture (the share of image goals), and the
    current views (find_target), a step's views (verify) or the frontier images (explore_frontier) at their
    caps."""
    subtasks = [s for e in episodes for s in e.subtasks]
    goal_share = sum(s.goal.type == "image" for s in subtasks) / max(len(subtasks), 1)
    reasoning = config.reasoning
    shown = {
        "find_target": reasoning.max_current_views,
        "verify": reasoning.max_current_views,
        "explore_frontier": reasoning.max_frontier_images,
    }
    return goal_share + shown.get(template, 0)


def estimate_run(
    dataset: Dataset,
    episodes: Sequence[Episode],
    config: MSGNavConfig,
    *,
    concurrency: int,
    rpm: int | None,
    reference: RunFolder | None = None,
    cache: ReplyCache | None = None,
) -> RunEstimate:
    """The estimate of the module docstring for ``episodes`` under ``config``; sends nothing."""
    subtasks = sum(len(e.subtasks) for e in episodes)
    cached = reference_replies = None
    latency, latency_source = ASSUMED_LATENCY_S, "assumed"
    if provider_info(config.vlm.model).local:
        latency, latency_source = 0.0, "a local provider's, not known without --estimate-from"
    if reference is not None:
        decisions = reference.decisions()
        scale = subtasks / max(len(reference.results()), 1)
        templates = _reference_templates(decisions, scale)
        keys = {key for decision in decisions for key in decision.cache_keys}
        reference_replies = len(keys)
        cached = sum(cache.holds(key) for key in sorted(keys)) if cache is not None else 0
        asked = [d for d in decisions if d.requests > 0]
        if asked:
            latency = sum(d.latency_s / d.requests for d in asked) / len(asked)
            latency_source = f"measured on {len(asked)} calls of the reference run"
        source = f"reference run {reference.path}"
        uncached_share = 1.0 - cached / reference_replies if reference_replies else 1.0
    else:
        calls = station_calls(dataset, episodes, config)
        templates = [
            TemplateEstimate(
                t,
                calls[t],
                calls[t] * station_tokens_in(t, images_per_call(t, episodes, config), config),
                calls[t] * REPLY_TOKENS,
            )
            for t in TEMPLATE_ORDER
            if t in calls
        ]
        source = "the routes' stations"
        uncached_share = 1.0
    calls_total = sum(t.calls for t in templates)
    requests = calls_total * uncached_share
    cost, price_source = estimated_cost(
        config,
        sum(t.tokens_in for t in templates) * uncached_share,
        sum(t.tokens_out for t in templates) * uncached_share,
    )
    time_s = max(requests * latency / max(concurrency, 1), 60.0 * requests / rpm if rpm else 0.0)
    return RunEstimate(
        subtasks=subtasks,
        source=source,
        templates=templates,
        cached=cached,
        reference_replies=reference_replies,
        cost_usd=cost,
        price_source=price_source,
        requests=requests,
        time_s=time_s,
        latency_s=latency,
        latency_source=latency_source,
        concurrency=concurrency,
        rpm=rpm,
    )


def _reference_templates(decisions: Sequence[DecisionRecord], scale: float) -> list[TemplateEstimate]:
    totals: dict[str, list[float]] = {}
    for decision in decisions:
        if decision.raw_reply is None and not decision.cache_keys:
            continue  # a call that failed: not a call the run answered
        figures = totals.setdefault(decision.template, [0.0, 0.0, 0.0])
        figures[0] += 1
        figures[1] += decision.tokens_in
        figures[2] += decision.tokens_out
    order = [t for t in TEMPLATE_ORDER if t in totals] + sorted(set(totals) - set(TEMPLATE_ORDER))
    return [TemplateEstimate(t, *(value * scale for value in totals[t])) for t in order]
