"""The MSGNav decision step: call order, KSS/verify/AVU/CLR switches, memory rendering, failures.

The VLM is a scripted local provider (``local/scripted``) that travels the real render -> litellm -> parse
path; the graph is built from the tiny dataset with the gt plugin. In the tiny scene frame 0 (station 0,
looking +z) shows the chair, frame 2 (station 1, looking +z) shows the chair and the table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import numpy as np
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.config import MSGNavConfig
from msgnav_replay.dataset import Dataset
from msgnav_replay.graph import GraphBuilder
from msgnav_replay.navigation import Frontier
from msgnav_replay.perception import load_perception
from msgnav_replay.reasoning import OracleTruth
from msgnav_replay.reasoning.agent import DecisionError, MSGNavAgent, StepInputs, drawn_frontier
from msgnav_replay.reasoning.avu import adaptive_vocabulary_update
from msgnav_replay.reasoning.clr import DecisionMemory
from msgnav_replay.vlm import ProviderRequest, VLMClient, register_local_provider, unregister_local_provider


class ScriptedProvider:
    """Answers each template from a queue of scripted replies; an Exception instance is raised instead."""

    def __init__(self, script: dict[str, list]):
        self.script = {template: list(replies) for template, replies in script.items()}
        self.seen: list[ProviderRequest] = []

    def complete(self, messages, request):
        self.seen.append(request)
        reply = self.script[request.template].pop(0)
        if isinstance(reply, Exception):
            raise reply
        return reply


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    dataset = Dataset(write_tiny_dataset(tmp_path_factory.mktemp("agent") / "tiny"))
    return dataset.scene(dataset.episodes[0].scene), dataset.episodes[0]


def make_config(**reasoning) -> MSGNavConfig:
    config = MSGNavConfig()
    config.vlm.model = "local/scripted"
    config.vlm.cache_policy = "off"
    config.perception.min_mask_pixels = 1  # the tiny dataset's instance patches are 5 x 5 pixels
    config.graph.min_points = 1
    config.graph.dbscan_min_points = 1
    for key, value in reasoning.items():
        setattr(config.reasoning, key, value)
    return config


def make_agent(
    scene,
    config,
    script,
    *,
    vocabulary=("chair", "table"),
    stations=(0, 1),
    sees_ground_truth=False,
    follows_frontiers=True,
):
    scene, _ = scene
    provider = ScriptedProvider(script)

    def factory() -> ScriptedProvider:
        return provider

    factory.sees_ground_truth = sees_ground_truth  # declared by the factory, as an oracle plugin's class does
    register_local_provider("scripted", factory)
    builder = GraphBuilder(config.graph, load_perception("gt", config.perception, scene), list(vocabulary))
    for station in stations:
        for record in scene.frames_by_station[station]:
            builder.add_frame(scene.load_frame(record))
    agent = MSGNavAgent(
        config,
        VLMClient(config.vlm, cache=None),
        builder,
        load_frame=scene.load_frame,
        follows_frontiers=follows_frontiers,
    )
    return agent, provider


@pytest.fixture(autouse=True)
def _unregister():
    yield
    unregister_local_provider("scripted")


def frontier(index: int, frame_id: int, x: float) -> Frontier:
    return Frontier(
        index=index,
        position=np.array([x, 0.0, 0.0]),
        cells=np.zeros((1, 2), np.int64),
        size=5,
        frame_id=frame_id,
    )


def inputs(scene, step: int, *, frontiers=(), ground_truth=None) -> StepInputs:
    _, episode = scene
    return StepInputs(
        goal=episode.subtasks[0].goal,
        goal_image=None,
        current_frame_ids=[2, 3],
        recent_frame_ids=[],
        frontiers=list(frontiers),
        step_index=step,
        ground_truth=ground_truth,
    )


def chair_id(agent) -> int:
    return next(i for i, o in agent.graph.objects.items() if o.category == "chair")


def test_rejected_target_goes_back_to_exploration_and_into_memory(scene):
    config = make_config()
    agent, provider = make_agent(scene, config, {})
    chair = chair_id(agent)
    provider.script = {
        "kss_select": [f"{chair}"] * 2,
        "find_target": [f"Object {chair}", "Continue Exploration"],
        "verify": ["No"],
        "explore_frontier": ["Frontier 3", "Frontier 2"],
    }
    frontiers = [frontier(0, 0, 1.0), frontier(1, 4, 2.0)]
    first = agent.step(inputs(scene, 0, frontiers=frontiers))
    assert [call.template for call in first.calls] == [
        "kss_select",
        "find_target",
        "verify",
        "explore_frontier",
    ]
    # explore_frontier shows the two frontier images: Image 1 = frontier 0, Image 2 = frontier 1. "Frontier 3"
    # is not shown: invalid, one repair, then the scripted "Frontier 2" names frontier 1.
    assert first.kind == "frontier" and first.frontier_index == 1
    assert first.verified is False and first.rejected_ids == [chair]
    assert first.calls[-1].answer.repair_count == 1
    assert [(e.kind, e.outcome) for e in agent.memory.entries] == [
        ("target", "rejected"),
        ("frontier", "pending"),
    ]

    second = agent.step(inputs(scene, 1, frontiers=frontiers[:1]))
    find_text = second.calls[1].prompt.text
    assert f"Step 1: Object {chair} (chair) -> rejected by verification" in find_text
    assert "do not choose them again" in find_text
    assert "Step 1: Frontier at (x=2.0, z=0.0) -> explored, target not found there" in find_text
    assert [call.template for call in second.calls] == [
        "kss_select",
        "find_target",
    ]  # one frontier: no question
    assert second.kind == "frontier" and second.frontier_index == 0


def test_route_mode_remembers_a_chosen_frontier_without_claiming_it_was_explored(scene):
    # Route mode never goes toward the chosen frontier (the recorded route goes on): the memory keeps the
    # choice, with no outcome it did not have.
    agent, provider = make_agent(scene, make_config(), {}, follows_frontiers=False)
    provider.script = {
        "kss_select": ["0", "0"],
        "find_target": ["Continue Exploration", "Continue Exploration"],
        "explore_frontier": ["Frontier 2"],
    }
    frontiers = [frontier(0, 0, 1.0), frontier(1, 4, 2.0)]
    agent.step(inputs(scene, 0, frontiers=frontiers))
    second = agent.step(inputs(scene, 1, frontiers=frontiers[:1]))
    assert [(e.kind, e.outcome) for e in agent.memory.entries] == [
        ("frontier", "chosen"),
        ("frontier", "chosen"),
    ]
    find_text = second.calls[1].prompt.text
    assert "Frontier at (x=2.0, z=0.0) -> chosen\n" in find_text
    assert "explored" not in find_text


def test_continue_exploration_skips_verification(scene):
    agent, provider = make_agent(scene, make_config(), {})
    provider.script = {
        "kss_select": ["0"],
        "find_target": ["Continue Exploration"],
        "explore_frontier": ["Frontier 2"],
    }
    outcome = agent.step(inputs(scene, 0, frontiers=[frontier(0, 0, 1.0), frontier(1, 4, 2.0)]))
    assert [call.template for call in outcome.calls] == ["kss_select", "find_target", "explore_frontier"]
    assert outcome.kind == "frontier" and outcome.frontier_index == 1 and outcome.verified is None


@pytest.mark.parametrize("fallback", ["first", "random"])
def test_an_unusable_frontier_answer_takes_the_first_frontier_or_one_drawn_from_its_call(scene, fallback):
    # Three frontiers with images; "Frontier 9" and its repair "nothing" name none: the parser falls back.
    agent, provider = make_agent(scene, make_config(frontier_fallback=fallback), {})
    provider.script = {
        "kss_select": ["0"],
        "find_target": ["Continue Exploration"],
        "explore_frontier": ["Frontier 9", "nothing"],
    }
    frontiers = [frontier(0, 0, 1.0), frontier(1, 4, 2.0), frontier(2, 2, 3.0)]
    outcome = agent.step(inputs(scene, 0, frontiers=frontiers))
    call = outcome.calls[-1]
    assert call.answer.fallback_used and call.answer.decision == 1  # the parser's fallback: Image 1
    if fallback == "first":
        assert outcome.frontier_index == 0 and "explore_frontier: Frontier 0" in outcome.reason
    else:  # int(sha256("0:KEY")) mod 3 picks among the images 1, 2, 3 (frontiers 0, 1, 2)
        expected = int(hashlib.sha256(f"0:{call.answer.cache_keys[0]}".encode()).hexdigest(), 16) % 3
        assert outcome.frontier_index == expected
        assert f"unusable answer, drawn: Frontier {expected}" in outcome.reason
        assert drawn_frontier([1, 2, 3], 0, call.answer.cache_keys[0]) == expected + 1


def test_verified_target_ends_the_step_and_key_images_come_from_the_cover(scene):
    agent, provider = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    provider.script = {"kss_select": [f"{chair}"], "find_target": [f"Object {chair}"], "verify": ["Yes"]}
    outcome = agent.step(inputs(scene, 0))
    assert [call.template for call in outcome.calls] == ["kss_select", "find_target", "verify"]
    assert outcome.kind == "target" and outcome.object_id == chair and outcome.verified is True
    # The only edge (chair, table) is seen in frame 2 alone: the key subgraph is both objects and frame 2.
    assert outcome.key_frame_ids == [2]
    assert sorted(outcome.key_object_ids) == sorted(agent.graph.objects)
    # Image 1 = key frame 2, Images 2-3 = current views 2, 3; verification shows the step's views 2, 3.
    assert outcome.calls[1].answer.images_sent == 3 and outcome.calls[2].answer.images_sent == 2
    # The paper's images per query counts the key image only (not the views): 1 of the 3 images.
    assert [call.key_images for call in outcome.calls] == [None, 1, None]
    assert not outcome.calls[1].capped


def test_a_binding_image_cap_marks_the_find_target_call_capped(scene):
    config = make_config()
    config.kss.max_images = 0  # the (chair, table) edge keeps no image
    agent, provider = make_agent(scene, config, {})
    chair = chair_id(agent)
    provider.script = {"kss_select": [f"{chair}"], "find_target": ["Continue Exploration"]}
    outcome = agent.step(inputs(scene, 0))
    find_target = outcome.calls[1]
    assert find_target.template == "find_target" and find_target.key_images == 0 and find_target.capped


def test_switches_turn_calls_off(scene):
    agent, provider = make_agent(scene, make_config(verify=False), {})
    agent.config.kss.enabled = False
    chair = chair_id(agent)
    provider.script = {"find_target": [f"Object {chair}"]}
    outcome = agent.step(inputs(scene, 0))
    assert [call.template for call in outcome.calls] == ["find_target"]
    assert outcome.kind == "target" and outcome.verified is None
    # Without KSS the prompt lists every object of the graph.
    shown = [o["id"] for o in outcome.calls[0].prompt.context["objects"]]
    assert shown == sorted(agent.graph.objects)


def test_avu_adds_the_category_and_the_redetected_object_becomes_the_candidate(scene):
    # Vocabulary without "table": the gt plugin reports only the chair. find_target's Images 1, 2 are the
    # views 2, 3 (no key images: the chair has no edge), so "Image 1, table" names frame 2, which shows
    # the table.
    config = make_config(verify_names_category=True)  # the verify prompt names the candidate
    agent, provider = make_agent(scene, config, {}, vocabulary=("chair",))
    assert {o.category for o in agent.graph.objects.values()} == {"chair"}
    provider.script = {"kss_select": ["0"], "find_target": ["Image 1, Table."], "verify": ["Yes"]}
    outcome = agent.step(inputs(scene, 0))
    table = next(i for i, o in agent.graph.objects.items() if o.category == "table")
    assert outcome.new_categories == ["table"] and "table" in agent.graph.vocabulary
    assert outcome.vocabulary_update.frame_id == 2 and outcome.vocabulary_update.new_object_ids == (table,)
    assert outcome.kind == "target" and outcome.object_id == table
    assert agent.vocabulary_log.added_categories == ["table"] and agent.vocabulary_log.initial_size == 1
    assert provider.seen[-1].variables["candidate"] == {"id": table, "category": "table"}


def test_failed_call_raises_decision_error_and_rolls_back_memory(scene):
    agent, provider = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    provider.script = {
        "kss_select": [f"{chair}"] * 2,
        "find_target": ["Continue Exploration", f"Object {chair}"],
        "verify": [RuntimeError("provider crashed")],
        "explore_frontier": [],
    }
    agent.step(inputs(scene, 0, frontiers=[frontier(0, 0, 1.0)]))
    before = agent.memory.entries
    with pytest.raises(DecisionError) as raised:
        agent.step(inputs(scene, 1, frontiers=[frontier(0, 0, 1.0)]))
    assert raised.value.template == "verify" and raised.value.step_index == 1
    assert [call.template for call in raised.value.calls] == ["kss_select", "find_target"]
    assert agent.memory.entries == before  # the pending frontier was not marked explored


def test_ground_truth_reaches_only_a_provider_that_declares_it_sees_it(scene):
    truth = OracleTruth(target_object_ids=(0,), target_category="chair")
    agent, provider = make_agent(scene, make_config(), {})
    provider.script = {"kss_select": ["0"], "find_target": ["Continue Exploration"]}
    agent.step(inputs(scene, 0, ground_truth=lambda: truth))
    assert provider.seen and all(request.context.ground_truth is None for request in provider.seen)
    agent, provider = make_agent(scene, make_config(), {}, sees_ground_truth=True)
    provider.script = {"kss_select": ["0"], "find_target": ["Continue Exploration"]}
    agent.step(inputs(scene, 0, ground_truth=lambda: truth))
    assert provider.seen and all(request.context.ground_truth == truth for request in provider.seen)


def test_reset_subtask_clears_memory_but_keeps_graph_and_vocabulary(scene):
    agent, provider = make_agent(scene, make_config(), {}, vocabulary=("chair",))
    provider.script = {"kss_select": ["0"], "find_target": ["Image 1, table"], "verify": ["No"]}
    agent.step(inputs(scene, 0))
    objects = set(agent.graph.objects)
    assert len(agent.memory.entries) == 1
    agent.reset_subtask()
    assert (
        agent.memory.entries == ()
        and set(agent.graph.objects) == objects
        and "table" in agent.graph.vocabulary
    )


def test_memory_renders_choices_and_outcomes():
    memory = DecisionMemory()
    memory.record_frontier(0, (1.25, 0.0, -2.0))
    memory.record_target(1, 7, "sofa", "rejected")
    memory.record_target(2, 9, "sofa")
    assert memory.resolve_pending("explored", kind="frontier") == 1
    memory.resolve_pending("reached", kind="target")
    assert memory.for_prompt() == [  # steps counted from 1, as the prompts count the current step
        {"step": 1, "decision": "Frontier at (x=1.2, z=-2.0)", "outcome": "explored, target not found there"},
        {"step": 2, "decision": "Object 7 (sofa)", "outcome": "rejected by verification"},
        {"step": 3, "decision": "Object 9 (sofa)", "outcome": "reached"},
    ]
    assert memory.avoided_object_ids() == {7}
    off = DecisionMemory(enabled=False)
    off.record_target(0, 7, "sofa", "rejected")
    assert off.for_prompt() == []


def test_avu_with_a_known_category_adds_nothing_and_finds_the_existing_object(scene):
    agent, _ = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    update = adaptive_vocabulary_update(agent.builder, agent.frame(2), " Chair.", step=4)
    assert update.category == "chair" and update.added is False
    assert (
        update.detected_object_ids == (chair,)
        and update.new_object_ids == ()
        and update.candidate_id == chair
    )


def test_prompts_render_writes_what_would_be_sent(scene, tmp_path):
    dataset_root = str(scene[0].root.parent.parent)
    out = tmp_path / "render"
    overrides = [
        "--set",
        "perception.min_mask_pixels=1",
        "--set",
        "graph.min_points=1",
        "--set",
        "graph.dbscan_min_points=1",
    ]
    result = CliRunner().invoke(
        main,
        [
            "prompts",
            "render",
            dataset_root,
            "--episode",
            "tiny0-e0",
            "--station",
            "1",
            "--template",
            "find_target",
            "--out",
            str(out),
            *overrides,
        ],
    )
    assert result.exit_code == 0, result.output
    # Stations 0, 1 replayed: key image frame 2 (the chair-table edge), then the current views 2, 3.
    assert "Image 1: Object 0 (chair), Object 1 (table)" in result.output
    assert sorted(p.name for p in out.iterdir()) == [
        "image_01.jpg",
        "image_02.jpg",
        "image_03.jpg",
        "prompt.txt",
        "variables.json",
    ]
    bad = CliRunner().invoke(
        main,
        [
            "prompts",
            "render",
            dataset_root,
            "--episode",
            "tiny0-e0",
            "--station",
            "2",
            "--template",
            "verify",
            "--out",
            str(out),
            *overrides,
        ],
    )
    assert bad.exit_code != 0 and "station 2 is not on the route of subtask 0" in bad.output


def test_verification_shows_the_views_of_the_candidate_not_where_the_agent_stands(scene):
    # The graph is built from stations 0 and 1 (frames 0-3). The chair (x = 0.5, z = 1.25) is seen only by the
    # +z views (frames 0 and 2); the -z views (frames 1 and 3) look at the other wall.
    agent, provider = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    assert sorted(agent.graph.objects[chair].boxes) == [0, 2]
    step = dataclasses.replace(inputs(scene, 0), recent_frame_ids=[1, 3])  # the chair is not in these views
    assert agent.verification_views(step, chair) == [0, 2]
    provider.script = {"kss_select": [f"{chair}"], "find_target": [f"Object {chair}"], "verify": ["Yes"]}
    outcome = agent.step(step)
    verify = next(call for call in outcome.calls if call.template == "verify")
    assert len(verify.prompt.images) == 2  # the two views of the chair (an object goal: no goal image)

    # "recent": the views of the last steps, wherever the agent stands.
    agent, _ = make_agent(scene, make_config(verify_views="recent"), {})
    assert agent.verification_views(step, chair_id(agent)) == [1, 3]


def test_verify_prompt_names_no_candidate_unless_configured(scene):
    # Prompt 4 of the paper gives no identity: the model judges from the views alone.
    agent, _ = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    prompt, _ = agent.verify_prompt(chair, inputs(scene, 0))
    assert prompt.context["candidate"] is None
    assert "Object" not in prompt.text and "went to" not in prompt.text  # (the goal is a chair)
    # the default views are the candidate's best views from any time, and the text says so
    assert "These images are the agent's recorded views of the object it chose as the target" in prompt.text
    assert "last steps" not in prompt.text
    recent, _ = make_agent(scene, make_config(verify_views="recent"), {})
    prompt, _ = recent.verify_prompt(chair_id(recent), inputs(scene, 0))
    assert "These images are the agent's observations from the last steps, oldest first" in prompt.text
    named, _ = make_agent(scene, make_config(verify_names_category=True), {})
    prompt, _ = named.verify_prompt(chair_id(named), inputs(scene, 0))
    assert f"The agent went to Object {chair_id(named)} (chair)." in prompt.text


def test_verify_question_does_not_tell_providers_which_object_is_the_candidate(scene):
    # Over the same views the question is the same, whichever object the agent went to: neither the prompt
    # nor the provider context (what local/semantic reads) singles out the candidate or its category.
    agent, _ = make_agent(scene, make_config(verify_views="recent"), {})
    chair = chair_id(agent)
    table = next(i for i, o in agent.graph.objects.items() if o.category == "table")
    step = dataclasses.replace(inputs(scene, 0), recent_frame_ids=[2])  # frame 2 shows both
    chair_prompt, chair_context = agent.verify_prompt(chair, step)
    table_prompt, table_context = agent.verify_prompt(table, step)
    assert chair_prompt.text == table_prompt.text and chair_prompt.context == table_prompt.context
    assert chair_context == table_context
    assert chair_context.object_categories == {chair: "chair", table: "table"}


def test_find_target_gives_positions_edge_images_and_the_step_budget(scene):
    agent, provider = make_agent(scene, make_config(), {})
    chair = chair_id(agent)
    table = next(i for i, o in agent.graph.objects.items() if o.category == "table")
    provider.script = {"kss_select": [f"{chair}"], "find_target": ["Continue Exploration"]}
    step = dataclasses.replace(inputs(scene, 2), max_steps=5)
    text = agent.step(step).calls[1].prompt.text
    x, y, z = agent.graph.objects[chair].center
    assert f"Object {chair}: chair at ({x:.2f}, {y:.2f}, {z:.2f})" in text  # world frame, metres
    # The (chair, table) edge is seen in frame 2 alone, the one key image (Image 1).
    low, high = sorted((chair, table))
    names = {chair: "chair", table: "table"}
    assert f"Object {low} ({names[low]}) - Object {high} ({names[high]}): Image 1\n" in text
    assert "This is step 3 of at most 5 to find it." in text
    assert "may be wrong" in text


def node_only_config(**reasoning) -> MSGNavConfig:
    config = make_config(**reasoning)
    config.graph.variant = "node-only"  # no edges: the key subgraph of a focus object is that object alone
    return config


def test_find_target_answers_come_from_the_key_subgraph_unless_the_answer_set_is_widened(scene):
    # The focus step names the chair; without edges the key subgraph is the chair alone, and the table is
    # only in a current view. By default an "Object <table>" answer is no candidate; "listed" accepts it.
    for answer_set, accepted in (("key-subgraph", False), ("listed", True)):
        agent, provider = make_agent(scene, node_only_config(answer_set=answer_set, view_labels="all"), {})
        chair = chair_id(agent)
        table = next(i for i, o in agent.graph.objects.items() if o.category == "table")
        provider.script = {"kss_select": [f"{chair}"], "find_target": [f"Object {table}"], "verify": ["Yes"]}
        outcome = agent.step(inputs(scene, 0))
        assert outcome.key_object_ids == [chair]
        assert (outcome.kind == "target") is accepted, outcome.reason
        if not accepted:
            assert "not in the key subgraph" in outcome.reason


def test_current_views_list_the_key_objects_all_or_none(scene):
    listed = {}
    for labels in ("key", "all", "none"):
        agent, provider = make_agent(scene, node_only_config(view_labels=labels), {})
        provider.script = {"kss_select": [f"{chair_id(agent)}"], "find_target": ["Continue Exploration"]}
        views = agent.step(inputs(scene, 0)).calls[1].prompt.context["views"]
        listed[labels] = sorted({o["category"] for view in views for o in view["objects"]})
    # the views are frames 2 and 3 (the chair and the table in front of station 1); the key subgraph is
    # the chair alone
    assert listed == {"key": ["chair"], "all": ["chair", "table"], "none": []}


def test_frontier_prompt_carries_the_memory_only_when_configured(scene):
    for memory, expected in ((True, True), (False, False)):
        agent, provider = make_agent(scene, make_config(frontier_memory=memory), {})
        agent.memory.record_frontier(0, (1.0, 0.0, 0.0), "chosen")
        prompt, _, _ = agent.explore_prompt(
            inputs(scene, 1, frontiers=[frontier(0, 2, 1.0), frontier(1, 3, 2.0)])
        )
        assert bool(prompt.context["memory"]) is expected


def test_image_goals_carry_the_centre_cue_by_default(scene):
    agent, _ = make_agent(scene, make_config(), {})
    _, episode = scene
    image_goal = (
        next(s.goal for e in [episode] for s in e.subtasks if s.goal.type == "image")
        if any(s.goal.type == "image" for s in episode.subtasks)
        else None
    )
    goal = image_goal or dataclasses.replace(episode.subtasks[0].goal, type="image")
    assert agent.goal_variables(goal)["text"] == "the object shown near the centre of the goal image"
    config = make_config()
    config.prompts.image_goal_centre_cue = False
    paper, _ = make_agent(scene, config, {})
    assert paper.goal_variables(goal)["text"] == "the object shown in the goal image"
