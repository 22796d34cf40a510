"""GOAT-Bench subtasks resolved to what a format-v1 subtask needs: target instance ids, the view points
success is measured to, the description text or the image-goal camera (shared/formats/goat_hm3d.md,
sections 2-3 and 5).

An object subtask accepts every instance of its category and of the first goal's
``children_object_categories`` (goat-bench merges the child lists); a description or image subtask names
one instance by ``object_id``. An instance's id is the numeric suffix of its ``object_id``
(``fridge_14`` -> 14), the id semantic.txt lists and the instance images hold; the category is never
matched by name (GOAT's categories are mapped, semantic.txt's are raw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..._types import DatasetError
from ._goat import (
    MAX_DESCRIPTION_WORDS,
    GoatContent,
    GoatEpisode,
    GoatGoal,
    GoatTaskType,
    ImageGoal,
    description_words,
    goal_key,
)
from ._semantic_table import SemanticTable


@dataclass(frozen=True)
class ResolvedSubtask:
    """One GOAT subtask with its targets."""

    goal_type: GoatTaskType
    category: str
    """GOAT's goal category (ground truth for analysis; the agent gets it for object goals only)."""
    target_ids: tuple[int, ...]
    """semantic.txt ids of the instances that satisfy the goal, ascending."""
    viewpoints: np.ndarray
    """float64 [N, 3] every target goal's view-point positions (agent base on the floor, world frame)."""
    viewpoint_targets: np.ndarray
    """int64 [N] the target instance each view point is of."""
    text: str | None
    """The description (description goals; None when the file's ``lang_desc`` is null)."""
    image_goal: ImageGoal | None
    """The goal picture's camera (image goals)."""


def subtask_goals(content: GoatContent, episode: GoatEpisode, task_index: int) -> tuple[GoatGoal, ...]:
    """The goals a subtask accepts: for an object subtask every goal of its category and of the first
    goal's children categories (those the file lists), else the one goal whose object_id it names."""
    task = episode.tasks[task_index]
    goals = content.category_goals(episode, task.category)
    if task.object_id is not None:
        return tuple(g for g in goals if g.object_id == task.object_id)
    children = goals[0].children_categories if goals else ()
    return goals + tuple(g for child in children for g in content.category_goals(episode, child))


def resolve_subtask(
    content: GoatContent, episode: GoatEpisode, task_index: int, table: SemanticTable | None = None
) -> ResolvedSubtask:
    """The subtask's targets; with ``table``, every target id must be one of its instances."""
    task = episode.tasks[task_index]
    goals = subtask_goals(content, episode, task_index)
    if table is not None:
        for goal in goals:
            if goal.semantic_id not in table.instances:
                raise DatasetError(
                    content.path,
                    f"{goal.object_id!r} is instance {goal.semantic_id}, which {table.path} does not list "
                    "(GOAT-Bench needs HM3D-Sem v0.2)",
                    field=f"goals[{goal_key(episode.scene_id, goal.object_category)!r}]",
                )
    viewpoints = [vp.position for goal in goals for vp in goal.view_points]
    viewpoint_targets = [goal.semantic_id for goal in goals for _ in goal.view_points]
    return ResolvedSubtask(
        goal_type=task.goal_type,
        category=task.category,
        target_ids=tuple(sorted({goal.semantic_id for goal in goals})),
        viewpoints=np.array(viewpoints, dtype=np.float64).reshape(-1, 3),
        viewpoint_targets=np.array(viewpoint_targets, dtype=np.int64),
        text=goals[0].lang_desc if task.goal_type == "description" else None,
        image_goal=goals[0].image_goals[task.image_index] if task.image_index is not None else None,
    )


def exceeds_description_limit(
    content: GoatContent, episode: GoatEpisode, max_words: int = MAX_DESCRIPTION_WORDS
) -> bool:
    """Whether goat-bench's loader would drop the episode: one of its description subtasks' text has more
    than ``max_words`` words."""
    return any(
        goal.lang_desc is not None and description_words(goal.lang_desc) > max_words
        for k, task in enumerate(episode.tasks)
        if task.goal_type == "description"
        for goal in subtask_goals(content, episode, k)
    )


def goals_by_instance(content: GoatContent, scene_id: str) -> dict[int, GoatGoal]:
    """The goal naming each instance of one scene (the first, if several do): its GOAT category and
    description are the instance's ground truth in the dataset's objects table."""
    prefix = goal_key(scene_id, "")
    instances: dict[int, GoatGoal] = {}
    for key, goals in content.goals.items():
        if key.startswith(prefix):
            for goal in goals:
                instances.setdefault(goal.semantic_id, goal)
    return instances


def object_id_mismatches(content: GoatContent, table: SemanticTable) -> list[str]:
    """Goals whose object_id's category is not semantic.txt's category of that id (a sign that episodes
    and scenes come from different HM3D-Sem versions), as ``"fridge_14: semantic.txt says 'sink'"``."""
    notes = []
    for goals in content.goals.values():
        for goal in goals:
            instance = table.instances.get(goal.semantic_id)
            raw_category = goal.object_id.rpartition("_")[0]
            if instance is not None and instance.category != raw_category:
                notes.append(f"{goal.object_id}: semantic.txt says {instance.category!r}")
    return notes
