"""Key Subgraph Selection (Algorithm 1) on hand-built graphs whose covers are worked out by hand, and the
oracle's focus answer (the ``O_rel`` it feeds in)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _kss_graphs import make_graph
from msgnav_plugins.vlm.local_oracle import OracleProvider, focus_answer

from msgnav_replay.config import KSSConfig
from msgnav_replay.graph._objects import GraphObject
from msgnav_replay.reasoning import OracleTruth, QuestionContext
from msgnav_replay.reasoning.kss import (
    compress_graph,
    covered_graph,
    full_graph,
    greedy_image_cover,
    key_subgraph,
)
from msgnav_replay.vlm import ProviderRequest

# Objects 1..6; edges and the frames that show them (H is derived from E):
#   frame 10: (1,2) (1,3)          frame 12: (1,4) (1,5)
#   frame 11: (1,3) (1,4) (5,6)    frame 13: (1,2)
EDGE_FRAMES = {(1, 2): {10, 13}, (1, 3): {10, 11}, (1, 4): {11, 12}, (1, 5): {12}, (5, 6): {11}}
CATEGORIES = {1: "sofa", 2: "table", 3: "lamp", 4: "tv", 5: "chair", 6: "plant"}


@pytest.fixture
def graph():
    return make_graph(CATEGORIES, EDGE_FRAMES, rooms={1: "living room", 6: None})


def test_compress_graph_lists_adjacency(graph):
    compressed = compress_graph(graph)
    assert [entry["id"] for entry in compressed] == [1, 2, 3, 4, 5, 6]
    assert compressed[0] == {"id": 1, "category": "sofa", "room": "living room", "neighbors": [2, 3, 4, 5]}
    assert compressed[4]["neighbors"] == [1, 6]
    assert compressed[5] == {"id": 6, "category": "plant", "room": None, "neighbors": [5]}


def test_key_subgraph_matches_hand_worked_cover(graph):
    # U = {(1,2),(1,3),(1,4),(1,5)}; (5,6) does not touch O_rel = {1}.
    # Round 1 gains |H[I] ∩ U|: f10 = 2, f11 = 2, f12 = 2, f13 = 1 -> tie,
    # smallest id f10 (covers (1,2),(1,3)).
    # Round 2, U = {(1,4),(1,5)}: f11 = 1, f12 = 2, f13 = 0 -> f12. Two images; optimal, since 4 edges
    # and no image covers more than 2 of them.
    selected = key_subgraph(graph, [1], max_images=8)
    assert selected.object_ids == (1, 2, 3, 4, 5)
    assert selected.frame_ids == (10, 12)
    assert selected.images[0].covered_edges == ((1, 2), (1, 3))
    assert selected.images[1].covered_edges == ((1, 4), (1, 5))
    assert selected.edges == {(1, 2): 10, (1, 3): 10, (1, 4): 12, (1, 5): 12}
    assert selected.uncovered_edges == ()
    assert selected.candidate_images == 4


def test_default_config_sets_no_image_cap():
    # Ten edges of object 0, each seen in its own frame: Algorithm 1 needs ten images to cover them, and the
    # paper caps nothing (the former default of 8 left two edges without an image).
    star = make_graph(
        {0: "sofa", **{i: "lamp" for i in range(1, 11)}}, {(0, i): {100 + i} for i in range(1, 11)}
    )
    selected = key_subgraph(star, [0], KSSConfig().max_images)
    assert KSSConfig().max_images is None
    assert len(selected.frame_ids) == 10 and selected.uncovered_edges == ()


def test_key_subgraph_respects_image_cap(graph):
    selected = key_subgraph(graph, [1], max_images=1)
    assert selected.frame_ids == (10,)
    assert selected.uncovered_edges == ((1, 4), (1, 5))
    # Key objects are O_rel plus every neighbour (Algorithm 1), even those whose edges the cap left uncovered.
    assert selected.object_ids == (1, 2, 3, 4, 5)


def test_key_subgraph_with_two_related_objects_and_unknown_id(graph):
    # O_rel = {5, 6} (99 is not in the graph). U = {(1,5),(5,6)}: f11 covers (5,6), f12 covers (1,5);
    # gains 1 and 1 -> f11 first, then f12.
    selected = key_subgraph(graph, [5, 99, 6, 5], max_images=8)
    assert selected.related_ids == (5, 6)
    assert selected.dropped_related_ids == (99,)
    assert selected.object_ids == (5, 6, 1)
    assert selected.frame_ids == (11, 12)


def test_key_subgraph_of_object_without_edges_has_no_images():
    graph = make_graph({1: "sofa", 2: "bed"}, {})
    selected = key_subgraph(graph, [2], max_images=8)
    assert selected.object_ids == (2,)
    assert selected.images == ()


def test_self_edges_give_each_focus_object_one_of_its_images(graph):
    # O_rel = {6, 2}, 7 an isolated sofa seen in frame 20 only. Without self-edges U = {(1,2), (5,6)}:
    # f10 and f11 each cover one pair, f13 covers (1,2) -> f10 (smallest id on ties), then f11.
    graph.objects[7] = GraphObject(7, "sofa", graph.objects[1].points, frame_ids=[20])
    assert key_subgraph(graph, [6, 2, 7], max_images=None).frame_ids == (10, 11)
    # With them U also holds (6,6), (2,2), (7,7), shown by the frames of each: 6 in {11}, 2 in {10, 13},
    # 7 in {20}. Gains: f10 = 2 ((1,2), (2,2)), f11 = 2 ((5,6), (6,6)), f13 = 2, f20 = 1 -> f10; then
    # f11 = 2 -> f11; then f20 = 1 -> f20. The self pairs are no edges of the result.
    selected = key_subgraph(graph, [6, 2, 7], max_images=None, self_edges=True)
    assert selected.frame_ids == (10, 11, 20)
    assert [image.covered_edges for image in selected.images] == [((1, 2),), ((5, 6),), ()]
    assert selected.edges == {(1, 2): 10, (5, 6): 11} and selected.uncovered_edges == ()


def test_full_graph_is_every_object_and_every_image(graph):
    everything = full_graph(graph)
    assert everything.object_ids == (1, 2, 3, 4, 5, 6)
    assert everything.frame_ids == (10, 11, 12, 13)
    assert everything.images[1].covered_edges == ((1, 3), (1, 4), (5, 6))


def test_covered_graph_shows_every_edge_once(graph):
    # U = all 5 edges. Gains: f10 = 2, f11 = 3, f12 = 2, f13 = 1 -> f11 ((1,3),(1,4),(5,6)).
    # Then U = {(1,2),(1,5)}: f10 = 1, f12 = 1, f13 = 1 -> f10, then f12.
    covered = covered_graph(graph)
    assert covered.object_ids == (1, 2, 3, 4, 5, 6)
    assert covered.frame_ids == (11, 10, 12)
    assert covered.uncovered_edges == ()


def test_lazy_greedy_equals_plain_greedy_on_random_graphs():
    rng = np.random.default_rng(7)
    for _ in range(50):
        edges = [pair for pair in itertools.combinations(range(12), 2) if rng.random() < 0.3]
        frame_count = int(rng.integers(3, 15))
        frame_pairs = {frame: {edge for edge in edges if rng.random() < 0.25} for frame in range(frame_count)}
        chosen, left = greedy_image_cover(frame_pairs, set(edges), sorted(frame_pairs), None)
        assert [image.frame_id for image in chosen] == _plain_greedy(frame_pairs, set(edges))
        assert left == set(edges) - set().union(*frame_pairs.values())


def _plain_greedy(frame_pairs, uncovered):
    """Non-lazy reference: recompute every gain each round, max gain then smallest frame id."""
    order = []
    while uncovered:
        gain, frame_id = max((len(pairs & uncovered), -frame_id) for frame_id, pairs in frame_pairs.items())
        if gain == 0:
            break
        order.append(-frame_id)
        uncovered = uncovered - frame_pairs[-frame_id]
    return order


# Focus step of local/oracle: the fewest informative objects (Prompt 1).
FOCUS_GRAPH = [
    {"id": 1, "category": "sofa", "room": "living room", "neighbors": [2, 3]},
    {"id": 2, "category": "table", "room": "kitchen", "neighbors": [1, 4, 5]},
    {"id": 3, "category": "lamp", "room": "living room", "neighbors": [1, 5]},
    {"id": 4, "category": "tv", "room": "living room", "neighbors": [2]},
    {"id": 5, "category": "tv", "room": "living room", "neighbors": [2, 3]},
    {"id": 6, "category": "chair", "room": "bedroom", "neighbors": []},
    {"id": 7, "category": "sofa", "room": "bedroom", "neighbors": []},
]


@pytest.mark.parametrize(
    ("targets", "beside", "category", "expected"),
    [
        ({7, 1}, [2], "sofa", [1, 7]),  # targets in the graph: all of them, by id; nothing else
        ({9}, [9, 5, 3], "tv", [5]),  # not in the graph: the listed object seen beside it most often
        (set(), [], "tv", [4]),  # never seen: the first object of its category
        (set(), [], "plant", [1]),  # nothing to go on: the first listed object
    ],
)
def test_oracle_focus_answer_names_the_fewest_informative_objects(targets, beside, category, expected):
    assert focus_answer(FOCUS_GRAPH, targets, beside, category) == expected


def test_objects_seen_in_frames_most_first(graph):
    # Frames per object (from EDGE_FRAMES): 1: 10-13, 2: 10 13, 3: 10 11, 4: 11 12, 5: 11 12, 6: 11.
    # In {11, 13}: 1 twice, every other object once (ties by id).
    assert graph.objects_seen_in({11, 13}) == [1, 2, 3, 4, 5, 6]
    # In {12}: 1, 4, 5 once each (ties by id); none in {99}.
    assert graph.objects_seen_in({12}) == [1, 4, 5]
    assert graph.objects_seen_in({99}) == []


def test_oracle_focus_answer_through_the_provider_is_cut_to_top_k():
    truth = QuestionContext(ground_truth=OracleTruth(target_object_ids=(7, 1), target_category="sofa"))
    variables = {"goal": {"type": "object", "text": "sofa"}, "objects": FOCUS_GRAPH, "top_k": 1}
    request = ProviderRequest("kss_select", variables, truth)
    assert OracleProvider().complete([], request).splitlines() == ["1"]
    variables["top_k"] = 20
    assert OracleProvider().complete([], request).splitlines() == ["1", "7"]
