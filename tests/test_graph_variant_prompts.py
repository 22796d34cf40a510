"""The scene-graph variants of paper Table 4 reach the prompts: at one station of ``datasets/sample``,
rendered as ``msgnav-replay prompts render`` renders them, the ``text`` variant (the traditional graph) shows
its edges as relation words without images, ``node-only`` shows no edges, and ``m3dsg`` shows its edges as
images."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from msgnav_replay.cli._prompts import _render, _replay_to_station
from msgnav_replay.config import load_config

SAMPLE = Path(__file__).parents[1] / "datasets" / "sample"
RELATION_LINE = re.compile(r"^Object \d+ \([^)]+\) (on|under|next to|near) Object \d+ \([^)]+\)$", re.M)


@pytest.fixture(scope="module")
def rendered() -> dict[str, dict]:
    """{variant: {template: RenderedPrompt}} at the first station of s1-e0 (its two views replayed)."""
    prompts = {}
    for variant in ("m3dsg", "node-only", "text"):
        config = load_config(None, [f'graph.variant="{variant}"'])
        replay = _replay_to_station(str(SAMPLE), "s1-e0", 0, 22, config)
        prompts[variant] = {t: _render(replay, t, None, None) for t in ("kss_select", "find_target")}
    return prompts


def test_text_variant_shows_its_relations_in_both_graph_prompts(rendered):
    for template in ("kss_select", "find_target"):
        text, node_only = rendered["text"][template], rendered["node-only"][template]
        assert RELATION_LINE.search(text.text), template
        assert text.text != node_only.text, template
        assert not RELATION_LINE.search(node_only.text), template
        assert not RELATION_LINE.search(rendered["m3dsg"][template].text), template
    # The relations are the edges of the compressed graph too: the neighbour lists are not empty.
    assert "-> none" in rendered["node-only"]["kss_select"].text
    assert re.search(r"^\d+: .* -> \d", rendered["text"]["kss_select"].text, re.M)


def test_only_the_multimodal_graph_sends_edge_images(rendered):
    views = len(rendered["node-only"]["find_target"].images)  # the current views, nothing else
    assert views > 0 and len(rendered["text"]["find_target"].images) == views
    assert len(rendered["m3dsg"]["find_target"].images) > views
    assert "Images of the scene graph" in rendered["m3dsg"]["find_target"].text
    assert "Images of the scene graph" not in rendered["text"]["find_target"].text
