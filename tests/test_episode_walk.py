"""The agent's walk between subtasks and to the final viewpoint: explore mode starts a subtask where the
previous one stopped, and the final leg is walked, observed and counted in both modes (GOAT-Bench)."""

import math

import numpy as np
import pytest
from _tiny_dataset import write_tiny_dataset

from msgnav_replay.config import MSGNavConfig
from msgnav_replay.dataset import Dataset
from msgnav_replay.navigation import geodesic_distance, polyline_length
from msgnav_replay.replay import EpisodeReplay
from msgnav_replay.replay._explore import explore_step_budget
from msgnav_replay.replay._last_mile import leg_steps


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Dataset:
    return Dataset(write_tiny_dataset(tmp_path_factory.mktemp("walk") / "tiny"))


def replay(dataset: Dataset, mode: str) -> tuple[EpisodeReplay, list]:
    config = MSGNavConfig()
    config.vlm.model = "local/oracle"
    # the tiny dataset draws objects as 5x5 patches: small masks, few points per detection
    config.perception.min_mask_pixels = 4
    config.graph.dbscan_min_points = config.graph.min_points = 2
    config.navigation.walk_step_length = 0.25  # legs here are under 1 m: several steps each
    episode = next(e for e in dataset.episodes if e.episode_id == "tiny0-e0")
    runner = EpisodeReplay(dataset, episode, config, mode=mode, cache=None)
    return runner, runner.run(fail_fast=True)


def test_explore_mode_starts_the_next_subtask_where_the_agent_stopped(tiny):
    """Guards the teleport: the next subtask started at the previous subtask's last station, up to 2 m from
    where the agent stopped, and its L* was measured from there."""
    runner, record = replay(tiny, "explore")
    first, second = record.traces
    assert record.results[0].stopped  # the chair was verified and the agent walked to its viewpoint
    stop = np.array(first.final_position)
    assert not any(np.allclose(stop, s.position) for s in runner.scene.stations.values())  # off the graph
    np.testing.assert_allclose(second.start_position, stop)
    np.testing.assert_allclose(second.path[0], stop)
    # L* of the second subtask is the exact geodesic from that stop to the table's nearest viewpoint
    viewpoints = tiny.episodes[0].subtasks[1].viewpoints
    assert record.results[1].shortest_path_length == pytest.approx(
        geodesic_distance(runner.scene.navmap, stop, viewpoints)
    )


@pytest.mark.parametrize("mode", ["route", "explore"])
def test_final_leg_is_walked_observed_and_counted(tiny, mode):
    """Guards the last mile: the leg to the viewpoint cost no step and the agent saw nothing on the way."""
    runner, record = replay(tiny, mode)
    result, trace = record.results[0], record.traces[0]
    assert result.stopped and result.target_chosen  # judged when chosen, not after the walk grew the graph
    decisions = len(trace.steps)
    # the leg: from the last station the agent decided at to where it stopped, along the trace's path
    last_station = np.array(trace.steps[-1].position)
    path = np.array(trace.path)
    start = int(np.flatnonzero(np.all(np.isclose(path, last_station), axis=1))[-1])
    leg = path[start:]
    length = float(np.linalg.norm(np.diff(leg, axis=0), axis=1).sum())
    assert length > 0.25  # more than one step of 0.25 m
    expected_steps = math.ceil(length / 0.25 - 1e-9)
    assert len(leg_steps(leg, 0.25)) == expected_steps
    assert result.steps == decisions + expected_steps
    # the path length counts the leg, in the one geodesic metric
    assert result.path_length == pytest.approx(polyline_length(runner.scene.navmap, path))
    assert result.path_length >= length - 1e-9


def test_vvd_candidates_stand_at_the_datasets_camera_height(tmp_path):
    """Guards the dataset's ``camera_height``: it was read but never used, VVD always took the config's
    1.5 m. With ``vvd.camera_height`` unset (the default), the candidates are at the height the dataset says
    its views were taken at (here 1.2 m above the floor)."""
    import json

    root = write_tiny_dataset(tmp_path / "tiny")
    info = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps({**info, "camera_height": 1.2}))
    dataset = Dataset(root)
    floor_y = dataset.scene("tiny0").navmap.floor_y
    _, record = replay(dataset, "route")
    heights = {round(c[1] - floor_y, 9) for c in record.traces[0].vvd.candidates}
    assert heights == {1.2}


@pytest.mark.parametrize(("mode", "follows"), [("route", False), ("explore", True)])
def test_only_explore_mode_tells_the_agent_it_goes_toward_its_frontiers(tiny, mode, follows):
    """Route mode keeps to the recorded route: a chosen frontier is not remembered as explored."""
    config = MSGNavConfig()
    config.vlm.model = "local/oracle"
    runner = EpisodeReplay(tiny, tiny.episodes[0], config, mode=mode, cache=None)
    assert runner.agent.follows_frontiers is follows


def test_find_target_is_told_the_explore_loops_step_budget_and_no_route_length_in_route_mode(tiny):
    """Prompt 2's "step c of max" in explore mode is the loop's budget; in route mode no prompt tells the
    model how long its recorded route is (that would tell how near the target is)."""
    runner, record = replay(tiny, "explore")
    area = float(runner.scene.navmap.navigable.sum()) * runner.scene.navmap.resolution**2
    budget = explore_step_budget(area, None)
    first = next(d for d in record.decisions if d.template == "find_target" and d.subtask_index == 0)
    assert f"This is step 1 of at most {budget} to find it." in first.text
    _, routed = replay(tiny, "route")
    assert routed.decisions and not [d for d in routed.decisions if "of at most" in d.text]


def test_results_count_the_key_images_of_the_find_target_prompts(tiny):
    """kss.key_images_per_query is fed by the key images each find_target prompt listed, not by its views."""
    _, record = replay(tiny, "route")
    for result in record.results:
        prompts = [
            d.text
            for d in record.decisions
            if d.template == "find_target" and d.subtask_index == result.subtask_index
        ]
        listed = sum(
            len(text.split("Images of the scene graph")[1].split("\n\n")[0].splitlines()) - 1
            for text in prompts
            if "Images of the scene graph" in text
        )
        assert result.key_images == listed and result.capped_queries == 0
    assert sum(r.key_images for r in record.results) > 0
