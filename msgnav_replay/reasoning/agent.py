"""One MSGNav decision step (paper 3.3, the supplementary's end-to-end flow), in the public code's order:

1. **KSS focus** (``kss_select``, Prompt 1): the compressed graph goes to the VLM, which names the top-k
   related objects; Algorithm 1 prunes the graph to the key subgraph (:mod:`.kss`). With KSS off the full
   graph is used.
2. **Find target** (``find_target``, Prompt 2) over the key subgraph's objects and images, the current views,
   the goal and the decision memory (CLR, :mod:`.clr`). ``Image i, <category>`` triggers the Adaptive
   Vocabulary Update (:mod:`.avu`), whose new object becomes the candidate.
3. **Verify** (``verify``, Prompt 4) a candidate over the views that show it (or, configurably, the views of
   the last ``verify_steps`` steps); a rejected
   candidate goes into the memory and the step goes on to exploration.
4. **Explore frontier** (``explore_frontier``, Prompt 3) over the frontier images when no target is accepted
   (a single frontier is taken without asking; no frontier at all ends the step with ``stop``).

Every call (its rendered prompt and answer) is returned in :class:`StepOutcome`. A failed call (transport,
cache policy, template) raises :class:`DecisionError` after the step's memory changes have been rolled back.
"""

from __future__ import annotations

import hashlib
import logging
from collections import Counter, OrderedDict, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..dataset import DatasetError
from ..vlm import PromptError, PromptImageInput, RenderedPrompt, render_prompt
from ._context import NormalisedBox, OracleTruth, QuestionContext
from ._parse import declared_parser
from .avu import VocabularyLog, VocabularyUpdate, adaptive_vocabulary_update, box_area
from .clr import DecisionMemory
from .kss import KeySubgraph, Relation, all_relations, compress_graph, covered_graph, full_graph, key_subgraph

if TYPE_CHECKING:
    from ..config import MSGNavConfig, PromptConfig
    from ..dataset import Frame, Goal
    from ..graph import GraphBuilder
    from ..navigation import Frontier
    from ..vlm import VLMAnswer, VLMClient

logger = logging.getLogger(__name__)

IMAGE_GOAL_TEXT = "the object shown in the goal image"
IMAGE_GOAL_CENTRE_TEXT = "the object shown near the centre of the goal image"
"""An image goal's target with the centre cue (``prompts.image_goal_centre_cue``), as the public code
words it ("the target object shown near the center of the reference image")."""
FRAME_CACHE_SIZE = 64


class DecisionError(RuntimeError):
    """A VLM call of a decision step failed; the step's memory changes were rolled back.

    Attributes:
        template: the template of the failed call.
        step_index: the decision step.
        calls: the calls completed before the failure.
        new_categories: categories AVU added before the failure (re-detection results stay in the graph).
    """

    def __init__(
        self,
        template: str,
        step_index: int,
        cause: BaseException,
        calls: list[CallRecord],
        new_categories: list[str],
    ):
        self.template = template
        self.step_index = step_index
        self.cause = cause
        self.calls = calls
        self.new_categories = new_categories
        super().__init__(f"step {step_index}: {template} call failed: {type(cause).__name__}: {cause}")


@dataclass(frozen=True)
class StepInputs:
    """What the replay loop gives one decision step."""

    goal: Goal
    goal_image: np.ndarray | None
    """uint8 [H, W, 3] RGB for image goals, else None."""
    current_frame_ids: list[int]
    """The views taken at this step (already integrated into the graph)."""
    recent_frame_ids: list[int]
    """Views of the last ``verify_steps`` steps, oldest first, to verify with (empty: the agent's record)."""
    frontiers: list[Frontier]
    step_index: int
    """Steps of the subtask taken so far (0-based; in prompts the current step is ``step_index + 1``)."""
    max_steps: int | None = None
    """The subtask's step budget: the explore loop's (``navigation.explore_step_budget``, else max(50,
    2 * sqrt(scene area))); None in route mode, whose recorded route's length would tell the model how near
    the target is, and when not known."""
    ground_truth: Callable[[], OracleTruth] | None = None
    """Given only when the client's model declares ``sees_ground_truth`` (``local/oracle``); never passed
    to another provider. Called afresh for every question of the step, since AVU can add the target to
    the graph mid-step."""

    def current_ground_truth(self) -> OracleTruth | None:
        """The ground truth as it stands now (calling it when it is a function)."""
        return self.ground_truth() if self.ground_truth is not None else None


@dataclass(frozen=True)
class CallRecord:
    template: str
    prompt: RenderedPrompt
    answer: VLMAnswer
    context: QuestionContext
    """What the question told providers besides the prompt (e.g. which frontier each image shows)."""
    key_images: int | None = None
    """find_target: how many of its images are scene-graph images (the key subgraph's), not the goal image
    nor the current views; None for the other questions."""
    capped: bool = False
    """find_target: the ``kss.max_images`` cap left key edges without an image."""


@dataclass
class StepOutcome:
    """The step's decision and everything that led to it."""

    kind: Literal["target", "frontier", "stop"]
    object_id: int | None = None
    """The accepted target (kind "target")."""
    frontier_index: int | None = None
    """``Frontier.index`` of the chosen frontier (kind "frontier")."""
    calls: list[CallRecord] = field(default_factory=list)
    key_frame_ids: list[int] = field(default_factory=list)
    """The key images of the find-target prompt."""
    new_categories: list[str] = field(default_factory=list)
    """Categories AVU added to the vocabulary in this step."""
    verified: bool | None = None
    """Verification's verdict on the last candidate; None when nothing was verified."""
    related_ids: list[int] = field(default_factory=list)
    """``O_rel`` of the KSS focus step."""
    key_object_ids: list[int] = field(default_factory=list)
    key_subgraph: KeySubgraph | None = None
    """The (key or full) subgraph the find-target prompt showed."""
    rejected_ids: list[int] = field(default_factory=list)
    """Candidates verification rejected in this step."""
    vocabulary_update: VocabularyUpdate | None = None
    reason: str = ""
    """Why the step ended as it did, in words (for the decision log)."""


def drawn_frontier(indices: Sequence[int], seed: int, key: str) -> int:
    """``indices[r]``, r = int(sha256(f"{seed}:{key}")) mod len(indices): the frontier
    ``reasoning.frontier_fallback = "random"`` takes, the same for the same call and seed."""
    draw = int(hashlib.sha256(f"{seed}:{key}".encode()).hexdigest(), 16)
    return indices[draw % len(indices)]


class MSGNavAgent:
    """MSGNav's reasoning over a growing scene graph; one :meth:`step` per decision."""

    def __init__(
        self,
        config: MSGNavConfig,
        client: VLMClient,
        builder: GraphBuilder,
        load_frame: Callable[[int], Frame],
        *,
        follows_frontiers: bool = True,
    ):
        self.config = config
        self.follows_frontiers = follows_frontiers
        """The loop moves toward the chosen frontier (explore mode), so the next step's views are what came
        of it; False in route mode, where the recorded route goes on whatever is chosen and the memory keeps
        a chosen frontier as ``chosen``, never as ``explored``."""
        self.client = client
        self.builder = builder
        self._load_frame = load_frame
        self._frames: OrderedDict[int, Frame] = OrderedDict()
        self.memory = DecisionMemory(enabled=config.reasoning.clr)
        self.vocabulary_log = VocabularyLog(initial_size=len(builder.graph.vocabulary))
        self.skipped_frames: Counter[str] = Counter()
        """Prompt images left out because their frame could not be read, by error."""
        self._views_by_step: deque[list[int]] = deque(maxlen=max(config.reasoning.verify_steps, 1))

    @property
    def graph(self):
        return self.builder.graph

    # ------------------------------------------------------------------------------------------ lifecycle
    def reset_subtask(self) -> None:
        """A new subtask of the episode: the decision memory and recent views are cleared; the graph and the
        vocabulary persist (lifelong navigation)."""
        self.memory.clear()
        self._views_by_step.clear()

    def record_outcome(self, outcome: Literal["reached", "abandoned"]) -> None:
        """What became of the pending target choice (the loop knows: the agent stopped there, or gave up)."""
        self.memory.resolve_pending(outcome, kind="target")

    # ------------------------------------------------------------------------------------------ the step
    def step(self, inputs: StepInputs) -> StepOutcome:
        """One decision: focus, find target (+AVU), verify, explore; see the module docstring."""
        saved_memory, saved_views = self.memory.snapshot(), list(self._views_by_step)
        calls: list[CallRecord] = []
        new_categories: list[str] = []
        try:
            return self._step(inputs, calls, new_categories)
        except (_CallFailed, PromptError) as failure:
            self.memory.restore(saved_memory)
            self._views_by_step.clear()
            self._views_by_step.extend(saved_views)
            template = getattr(failure, "template", "prompt")
            cause = failure.cause if isinstance(failure, _CallFailed) else failure
            raise DecisionError(template, inputs.step_index, cause, calls, new_categories) from None

    def _step(self, inputs: StepInputs, calls: list[CallRecord], new_categories: list[str]) -> StepOutcome:
        reasoning = self.config.reasoning
        self.memory.resolve_pending("explored", kind="frontier")
        self._views_by_step.append(list(inputs.current_frame_ids))
        outcome = StepOutcome(kind="stop", calls=calls, new_categories=new_categories)

        subgraph = self.select_subgraph(inputs, calls)
        outcome.related_ids = list(subgraph.related_ids)
        outcome.key_object_ids = list(subgraph.object_ids)
        outcome.key_frame_ids = list(subgraph.frame_ids)
        outcome.key_subgraph = subgraph

        prompt, context, image_frames = self.find_target_prompt(inputs, subgraph)
        key_images = {"key_images": len(prompt.context["images"]), "capped": bool(subgraph.uncovered_edges)}
        decision = self._ask(prompt, context, calls, **key_images).decision
        candidate, reason = self._candidate(
            decision, image_frames, inputs, outcome, key_ids=set(subgraph.object_ids)
        )
        if candidate is not None and reasoning.verify:
            accepted = self._verify(candidate, inputs, calls)
            outcome.verified = accepted
            if not accepted:
                outcome.rejected_ids.append(candidate)
                self.memory.record_target(
                    inputs.step_index, candidate, self.graph.objects[candidate].category, "rejected"
                )
                reason = f"Object {candidate} rejected by verification"
                candidate = None
        if candidate is not None:
            self.memory.record_target(inputs.step_index, candidate, self.graph.objects[candidate].category)
            outcome.kind, outcome.object_id = "target", candidate
            outcome.reason = reason
            return outcome
        return self._explore(inputs, calls, outcome, reason)

    # ------------------------------------------------------------------------------------------ KSS
    def select_subgraph(self, inputs: StepInputs, calls: list[CallRecord]) -> KeySubgraph:
        """KSS (focus call + Algorithm 1) when enabled, else the full graph."""
        kss = self.config.kss
        if not kss.enabled:
            return full_graph(self.graph) if kss.no_kss_images == "all" else covered_graph(self.graph)
        if not self.graph.objects:
            return key_subgraph(self.graph, [], kss.max_images)
        prompt, context = self.kss_prompt(inputs)
        related = self._ask(prompt, context, calls).decision
        return key_subgraph(self.graph, related, kss.max_images, self_edges=kss.self_edges)

    def kss_prompt(self, inputs: StepInputs) -> tuple[RenderedPrompt, dict]:
        """Prompt 1: the compressed graph (with its text relations in the ``text`` variant) and top-k."""
        variables = {
            "goal": self.goal_variables(inputs.goal),
            "objects": compress_graph(self.graph),
            "relations": self._relation_entries(all_relations(self.graph)),
            "top_k": self.config.kss.top_k,
        }
        images = self._goal_images(inputs)
        return self._render("kss_select", variables, images), self._provider_context(inputs)

    # ------------------------------------------------------------------------------------------ find target
    def find_target_prompt(
        self, inputs: StepInputs, subgraph: KeySubgraph
    ) -> tuple[RenderedPrompt, dict, dict[int, int]]:
        """Prompt 2 over ``subgraph``: the key objects with their positions, the key images, the key edges
        with the key images that show each pair (the relationship attribution of the public code), the
        current views, the memory and the step budget. Returns the prompt, the provider context and
        {image index: frame id}."""
        graph = self.graph
        key_ids = set(subgraph.object_ids)
        images = self._goal_images(inputs)
        image_frames: dict[int, int] = {}
        image_boxes: dict[int, dict[int, NormalisedBox]] = {}

        def add_image(frame_id: int, shown_ids: set[int] | None) -> dict | None:
            frame = self.frame(frame_id)
            if frame is None:
                return None
            objects = [
                i
                for i in sorted(graph.objects)
                if frame_id in graph.objects[i].boxes and (shown_ids is None or i in shown_ids)
            ]
            boxes = {i: graph.objects[i].boxes[frame_id] for i in objects}
            images.append(PromptImageInput(frame.rgb, f"frame {frame_id}", boxes))
            index = len(images)
            image_frames[index] = frame_id
            image_boxes[index] = _normalised_boxes(boxes, frame.rgb.shape)
            return {
                "index": index,
                "objects": [{"id": i, "category": graph.objects[i].category} for i in objects],
            }

        key_images = [entry for image in subgraph.images if (entry := add_image(image.frame_id, key_ids))]
        edges = self._edge_entries(subgraph, {e["index"]: image_frames[e["index"]] for e in key_images})
        view_ids = list(dict.fromkeys(inputs.current_frame_ids))[: self.config.reasoning.max_current_views]
        labelled = {"key": key_ids, "all": None, "none": set()}[self.config.reasoning.view_labels]
        views = [entry for frame_id in view_ids if (entry := add_image(frame_id, labelled))]
        variables = {
            "goal": self.goal_variables(inputs.goal),
            "objects": [self._object_entry(i) for i in subgraph.object_ids],
            "images": key_images,
            "edges": edges,
            "relations": self._relation_entries(subgraph.relations),
            "views": views,
            "memory": self.memory.for_prompt(),
            "allow_new_category": self.config.reasoning.avu,
            "step": {"number": inputs.step_index + 1, "max": inputs.max_steps},
        }
        shown = {o["id"] for entry in key_images + views for o in entry["objects"]} | key_ids
        context = self._provider_context(
            inputs,
            image_boxes=image_boxes,
            image_frame_ids=image_frames,
            object_neighbors=self._neighbour_categories(shown),
        )
        return (
            self._render("find_target", variables, images),
            context,
            image_frames,
        )

    def _candidate(
        self,
        decision,
        image_frames: dict[int, int],
        inputs: StepInputs,
        outcome: StepOutcome,
        key_ids: set[int],
    ) -> tuple[int | None, str]:
        """The target candidate of a find-target decision (running AVU for an image answer). With
        ``reasoning.answer_set="key-subgraph"`` an ``Object <id>`` answer outside ``key_ids`` (the key
        subgraph's objects) is no candidate."""
        if decision.kind == "continue":
            return None, "find_target: Continue Exploration"
        if decision.kind == "object":
            object_id = decision.object_id
            if object_id not in self.graph.objects:
                return None, f"find_target named Object {object_id}, which is not in the graph"
            if self.config.reasoning.answer_set == "key-subgraph" and object_id not in key_ids:
                return None, f"find_target named Object {object_id}, which is not in the key subgraph"
            if self.config.reasoning.clr and object_id in self.memory.avoided_object_ids():
                return None, f"find_target chose Object {object_id} again after verification rejected it"
            return object_id, f"find_target: Object {object_id}"
        if not self.config.reasoning.avu:
            return None, "find_target proposed a new category with AVU off"
        frame_id = image_frames[decision.image_index]
        frame = self.frame(frame_id)
        if frame is None:
            return None, f"AVU: frame {frame_id} cannot be read again"
        update = adaptive_vocabulary_update(self.builder, frame, decision.category, step=inputs.step_index)
        self.vocabulary_log.updates.append(update)
        outcome.vocabulary_update = update
        if update.added:
            outcome.new_categories.append(update.category)
        if update.candidate_id is None:
            return None, f"AVU: no '{update.category}' detected in frame {frame_id}"
        return (
            update.candidate_id,
            f"AVU: '{update.category}' in frame {frame_id} -> Object {update.candidate_id}",
        )

    # ------------------------------------------------------------------------------------------ verify
    def verify_prompt(self, candidate: int, inputs: StepInputs) -> tuple[RenderedPrompt, dict]:
        """Prompt 4: the views :meth:`verification_views` picks, oldest first; the candidate is named only
        with ``reasoning.verify_names_category`` (the paper's prompt gives no identity). Providers get the
        detections boxed in the views (ids, boxes, categories, rooms, neighbours), never which of them is
        the candidate."""
        graph = self.graph
        images = self._goal_images(inputs)
        image_boxes: dict[int, dict[int, NormalisedBox]] = {}
        views = []
        for frame_id in self.verification_views(inputs, candidate):
            frame = self.frame(frame_id)
            if frame is None:
                continue
            boxes = {
                i: obj.boxes[frame_id] for i, obj in sorted(graph.objects.items()) if frame_id in obj.boxes
            }
            images.append(PromptImageInput(frame.rgb, f"frame {frame_id}", boxes))
            image_boxes[len(images)] = _normalised_boxes(boxes, frame.rgb.shape)
            views.append({"index": len(images)})
        named = self.config.reasoning.verify_names_category
        variables = {
            "goal": self.goal_variables(inputs.goal),
            "candidate": {"id": candidate, "category": graph.objects[candidate].category} if named else None,
            "views": views,
            "views_source": self.config.reasoning.verify_views,
        }
        seen = {i for boxes in image_boxes.values() for i in boxes}
        context = self._provider_context(
            inputs,
            image_boxes=image_boxes,
            object_neighbors=self._neighbour_categories(seen),
            object_categories={i: graph.objects[i].category for i in sorted(seen)},
            object_rooms={i: graph.objects[i].room for i in sorted(seen) if graph.objects[i].room},
        )
        return self._render("verify", variables, images), context

    def verification_views(self, inputs: StepInputs, candidate: int) -> list[int]:
        """Frames for verification, at most ``verify_steps * max_current_views``: with
        ``verify_views="candidate"`` the frames in which the candidate's mask box is largest (in frame-id
        order); with ``"recent"`` the loop's ``recent_frame_ids``, else the agent's record of its last
        ``verify_steps`` steps (the latest kept)."""
        reasoning = self.config.reasoning
        cap = max(reasoning.verify_steps, 1) * reasoning.max_current_views
        if reasoning.verify_views == "candidate":
            boxes = self.graph.objects[candidate].boxes
            largest = sorted(boxes, key=lambda frame_id: (-box_area(boxes[frame_id]), frame_id))[:cap]
            return sorted(largest)
        frames = inputs.recent_frame_ids or [f for views in self._views_by_step for f in views]
        return list(dict.fromkeys(frames))[-cap:]

    def _verify(self, candidate: int, inputs: StepInputs, calls: list[CallRecord]) -> bool:
        prompt, context = self.verify_prompt(candidate, inputs)
        return bool(self._ask(prompt, context, calls).decision)

    # ------------------------------------------------------------------------------------------ explore
    def explore_prompt(self, inputs: StepInputs) -> tuple[RenderedPrompt, dict, dict[int, Frontier]] | None:
        """Prompt 3 over the frontiers that have an image (at most ``max_frontier_images``, in the loop's
        order); None when no frontier has one."""
        graph = self.graph
        shown = [f for f in inputs.frontiers if f.frame_id is not None][
            : self.config.reasoning.max_frontier_images
        ]
        if not shown:
            return None
        images = self._goal_images(inputs)
        by_index: dict[int, Frontier] = {}
        categories: dict[int, tuple[str, ...]] = {}
        entries = []
        for frontier in shown:
            frame = self.frame(frontier.frame_id)
            if frame is None:
                continue
            images.append(
                PromptImageInput(frame.rgb, f"frontier {frontier.index} (frame {frontier.frame_id})")
            )
            index = len(images)
            by_index[index] = frontier
            categories[index] = tuple(
                sorted({o.category for o in graph.objects.values() if frontier.frame_id in o.boxes})
            )
            entries.append({"index": index})
        if not entries:
            return None
        variables = {
            "goal": self.goal_variables(inputs.goal),
            "frontiers": entries,
            "memory": self.memory.for_prompt() if self.config.reasoning.frontier_memory else [],
        }
        context = self._provider_context(
            inputs,
            frontier_categories=categories,
            frontier_ids={i: f.index for i, f in by_index.items()},
            frontier_sizes={i: f.size for i, f in by_index.items()},
        )
        return self._render("explore_frontier", variables, images), context, by_index

    def _explore(
        self, inputs: StepInputs, calls: list[CallRecord], outcome: StepOutcome, reason: str
    ) -> StepOutcome:
        if not inputs.frontiers:
            outcome.reason = f"{reason}; no frontiers left".lstrip("; ")
            return outcome
        rendered = self.explore_prompt(inputs) if len(inputs.frontiers) > 1 else None
        if len(inputs.frontiers) == 1:
            frontier = inputs.frontiers[0]
            outcome.reason = f"{reason}; the only frontier taken".lstrip("; ")
        elif rendered is None:
            frontier = inputs.frontiers[0]
            outcome.reason = f"{reason}; no frontier has an image, first frontier taken".lstrip("; ")
        else:
            prompt, context, by_index = rendered
            answer = self._ask(prompt, context, calls)
            drawn = answer.fallback_used and self.config.reasoning.frontier_fallback == "random"
            index = answer.decision
            if drawn:
                key = answer.cache_keys[0] if answer.cache_keys else ""
                index = drawn_frontier(sorted(by_index), self.config.seed, key)
            frontier = by_index[index]
            how = "unusable answer, drawn:" if drawn else "explore_frontier:"
            outcome.reason = f"{reason}; {how} Frontier {frontier.index}".lstrip("; ")
        position = tuple(float(v) for v in frontier.position)
        self.memory.record_frontier(
            inputs.step_index, position, "pending" if self.follows_frontiers else "chosen"
        )
        outcome.kind, outcome.frontier_index = "frontier", frontier.index
        return outcome

    # ------------------------------------------------------------------------------------------ helpers
    def goal_variables(self, goal: Goal) -> dict[str, str]:
        """The templates' ``goal``: what the goal type gives the agent (category, description or image)."""
        if goal.type == "object":
            return {"type": "object", "text": goal.category}
        if goal.type == "description":
            return {"type": "description", "text": goal.text or goal.category}
        centre = self.config.prompts.image_goal_centre_cue
        return {"type": "image", "text": IMAGE_GOAL_CENTRE_TEXT if centre else IMAGE_GOAL_TEXT}

    def frame(self, frame_id: int) -> Frame | None:
        """A stored frame, through a small LRU cache (prompt images reuse frames across steps); None (logged,
        counted in ``skipped_frames``) when it cannot be read: the prompt goes without that image."""
        frame = self._frames.get(frame_id)
        if frame is None:
            try:
                frame = self._load_frame(frame_id)
            except DatasetError as error:
                self.skipped_frames[error.describe()] += 1
                logger.warning("prompt image skipped: %s", error.describe())
                return None
            self._frames[frame_id] = frame
            if len(self._frames) > FRAME_CACHE_SIZE:
                self._frames.popitem(last=False)
        else:
            self._frames.move_to_end(frame_id)
        return frame

    def _goal_images(self, inputs: StepInputs) -> list[PromptImageInput]:
        if inputs.goal.type != "image":
            return []
        if inputs.goal_image is None:
            raise PromptError("an image goal needs its goal image (StepInputs.goal_image is None)")
        return [PromptImageInput(inputs.goal_image, "goal image")]

    def _object_entry(self, object_id: int) -> dict:
        """``{id, category, room, position}``; position: the centre [x, y, z] rounded to the centimetre, in
        metres in the world frame of the agent's poses (y up)."""
        obj = self.graph.objects[object_id]
        position = [round(float(v), 2) for v in obj.center]
        return {"id": object_id, "category": obj.category, "room": obj.room, "position": position}

    def _edge_entries(self, subgraph: KeySubgraph, key_frames: dict[int, int]) -> list[dict]:
        """The templates' ``edges``: per image edge of the key subgraph (covered, then any the image cap
        left), its two objects and the numbers of the shown key images (``key_frames``: {image index:
        frame id}) in which the pair was seen together; empty for a cut edge."""
        objects, frames_of = self.graph.objects, self.graph.edges
        pairs = sorted(set(subgraph.edges) | set(subgraph.uncovered_edges))
        return [
            {
                "objects": [{"id": i, "category": objects[i].category} for i in pair],
                "images": [index for index, frame in sorted(key_frames.items()) if frame in frames_of[pair]],
            }
            for pair in pairs
            if pair in frames_of and all(i in objects for i in pair)
        ]

    def _relation_entries(self, relations: Sequence[Relation]) -> list[dict]:
        """The templates' ``relations``: ``{"subject": {id, category}, "relation", "object": {id, category}}``
        per text relation (``text`` variant)."""
        objects = self.graph.objects

        def named(object_id: int) -> dict:
            return {"id": object_id, "category": objects[object_id].category}

        return [
            {"subject": named(subject), "relation": word, "object": named(target)}
            for subject, word, target in relations
            if subject in objects and target in objects
        ]

    def _neighbour_categories(self, object_ids: set[int]) -> dict[int, tuple[str, ...]]:
        graph = self.graph
        return {
            i: tuple(sorted({graph.objects[n].category for n in graph.neighbors(i) if n in graph.objects}))
            for i in sorted(object_ids)
            if i in graph.objects
        }

    def _provider_context(self, inputs: StepInputs, **facts: Any) -> QuestionContext:
        """What local providers may read besides the prompt; ground truth only when the model declares
        ``sees_ground_truth``."""
        truth = inputs.current_ground_truth() if self.client.sees_ground_truth else None
        return QuestionContext(vocabulary=tuple(self.graph.vocabulary), ground_truth=truth, **facts)

    def _render(self, template: str, variables: dict, images: Sequence[PromptImageInput]) -> RenderedPrompt:
        try:
            return render_question(template, variables, images, self.config.prompts)
        except PromptError as error:
            error.template = template
            raise

    def _ask(
        self,
        prompt: RenderedPrompt,
        context: QuestionContext,
        calls: list[CallRecord],
        *,
        key_images: int | None = None,
        capped: bool = False,
    ) -> VLMAnswer:
        """Ask ``prompt``, its answer read as the template declares (:func:`._parse.declared_parser`)."""
        try:
            parser = declared_parser(prompt.template, prompt.output)
            answer = self.client.ask(prompt, parser, provider_context=context)
        except Exception as error:  # transport, cache policy, provider: one typed error for the loop
            raise _CallFailed(prompt.template, error) from error
        calls.append(CallRecord(prompt.template, prompt, answer, context, key_images, capped))
        return answer


def render_question(
    template: str, variables: dict[str, Any], images: Sequence[PromptImageInput], config: PromptConfig
) -> RenderedPrompt:
    """One of MSGNav's questions rendered: an image goal's goal image is Image 1, shown without an entry,
    and every other image is named by an ``index`` of ``images``, ``views`` or ``frontiers``."""
    goal = variables.get("goal")
    leading = 1 if isinstance(goal, dict) and goal.get("type") == "image" else 0
    return render_prompt(template, variables, images, config, leading_images=leading)


class _CallFailed(Exception):
    def __init__(self, template: str, cause: BaseException):
        self.template = template
        self.cause = cause


def _normalised_boxes(
    boxes: dict[int, tuple[int, int, int, int]], shape: tuple[int, ...]
) -> dict[int, NormalisedBox]:
    """Pixel boxes -> (x0 / W, y0 / H, x1 / W, y1 / H): valid in the square prompt image (a plain resize)."""
    height, width = shape[:2]
    return {i: (x0 / width, y0 / height, x1 / width, y1 / height) for i, (x0, y0, x1, y1) in boxes.items()}
