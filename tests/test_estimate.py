"""The estimate before a run: ``eval --dry-run`` sends nothing (not even the model list) and writes nothing,
its call estimate from the routes bounds the run that follows, a reference run gives its own calls and the
replies already cached, and a model without a price needs --price-in/--price-out for --max-cost. (Within a
factor of 2 of a full run is measured on the sample, in the README.)"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from _openai_server import OpenAIServer
from test_eval_e2e import assert_clean_exit, build_dataset, eval_args, run_cli, scripted_vlm, summary

from msgnav_replay.config import MSGNavConfig, VLMConfig
from msgnav_replay.dataset import Dataset
from msgnav_replay.replay._estimate import station_calls, steps_until_in_sight
from msgnav_replay.vlm import call_price_usd

MODEL = "openai/scripted-vlm"
ESTIMATE = re.compile(
    r"estimate \((?P<source>[^)]*)\): (?P<subtasks>\d+) subtasks, ~(?P<calls>\d+) VLM calls"
)


def estimated_calls(output: str) -> tuple[str, int, int]:
    found = ESTIMATE.search(output)
    assert found, output
    return found["source"], int(found["subtasks"]), int(found["calls"])


def test_station_calls_stop_where_the_goal_is_first_in_sight(tmp_path):
    dataset = Dataset(build_dataset(tmp_path / "ds"))
    # stations at x = 0, 1, 2 (z = 0); goal viewpoints within 3 m of each: the chair's at x 0.5, the table's
    # at x 1.5 (z < 1). e0: the chair from its first station 0 (1 step), the table from station 0 seen before
    # (1 step); e1: the chair from its first station 2, 1.5 m away (1 step)
    assert [steps_until_in_sight(e, dataset.scene(e.scene)) for e in dataset.episodes] == [[1, 1], [1]]
    # the routes in full: 2 + 2 + 3 = 7 steps; find_target and kss_select sqrt(3 * 7), explore_frontier
    # sqrt(0 * 4) (each step but a subtask's last), verify sqrt(3 * 3)
    calls = station_calls(dataset, dataset.episodes, MSGNavConfig())
    assert calls == pytest.approx(
        {"find_target": 21**0.5, "explore_frontier": 0.0, "kss_select": 21**0.5, "verify": 3.0}
    )
    config = MSGNavConfig()
    config.kss.enabled, config.reasoning.verify = False, False
    assert set(station_calls(dataset, dataset.episodes, config)) == {"find_target", "explore_frontier"}


def test_a_route_that_never_comes_near_the_goal_is_walked_in_full(tmp_path):
    dataset = Dataset(build_dataset(tmp_path / "ds"))
    episode = dataset.episodes[1]  # route 2-1-0
    far = dataclasses.replace(episode.subtasks[0], viewpoints=np.array([[9.0, 0.0, 9.0]]))
    lost = dataclasses.replace(episode, subtasks=(far,))
    assert steps_until_in_sight(lost, dataset.scene(episode.scene)) == [3]


def test_dry_run_sends_nothing_and_bounds_the_run_a_reference_run_gives_its_calls(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=scripted_vlm) as server:
        server_args = ("--model", MODEL, "--api-base", server.base_url, "--concurrency", "2", "--rpm", "30")
        dry = run_cli(*eval_args(dataset, tmp_path / "dry", tmp_path / "cache", "--dry-run", *server_args))
        assert_clean_exit(dry, 0)
        assert server.request_count == 0 and server.model_list_requests == 0
        assert not (tmp_path / "dry").exists() and not (tmp_path / "cache").exists()
        source, subtasks, expected = estimated_calls(dry.output)
        # 2 * sqrt(21) + 3 = 12.2 (kss_select, find_target, verify)
        assert (source, subtasks, expected) == ("the routes' stations", 3, 12)
        for template in ("kss_select", "find_target", "verify", "explore_frontier"):
            assert re.search(rf"^  {template} +~\d+ calls", dry.output, re.M), dry.output
        # no price for the scripted model; 12.2 requests at 30 rpm: 24 s (at 2 s each, 2 at once: 12 s)
        assert "unpriced" in dry.output and "~24 s at 2 in flight, 30 rpm" in dry.output

        run = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *server_args[:4]))
        assert_clean_exit(run, 0)
        assert estimated_calls(run.output) == (source, subtasks, expected)  # the line before every run
        calls = summary(tmp_path / "run")["vlm"]["calls"]
        # the scripted VLM verifies e0's targets at once, but e1's chair only at its second station (4 steps,
        # not 3); the tiny room never offers two frontiers: 4 kss_select + 4 find_target + 3 verify
        assert summary(tmp_path / "run")["vlm"]["calls_by_template"] == {
            "find_target": 4,
            "kss_select": 4,
            "verify": 3,
        }
        assert calls == 11 and calls / 2 <= expected <= 2 * calls

        again = run_cli(
            *eval_args(dataset, tmp_path / "x", tmp_path / "cache", "--dry-run", *server_args[:4]),
            "--estimate-from",
            str(tmp_path / "run"),
        )
        assert_clean_exit(again, 0)
        assert server.request_count == calls  # the dry runs sent nothing
    # the reference run, same dataset: its own calls, all of them cached, nothing left to send
    assert estimated_calls(again.output) == (f"reference run {tmp_path / 'run'}", 3, calls)
    assert f"{calls}/{calls} cached, ~0 requests" in again.output


def test_max_cost_needs_a_price_and_given_prices_are_what_is_paid(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=scripted_vlm) as server:
        server_args = ("--model", MODEL, "--api-base", server.base_url, "--max-cost", "1")
        unpriced = run_cli(*eval_args(dataset, tmp_path / "a", tmp_path / "cache", *server_args))
        assert_clean_exit(unpriced, 2)
        assert "--price-in and --price-out" in unpriced.output and server.request_count == 0
        half = run_cli(
            *eval_args(dataset, tmp_path / "b", tmp_path / "cache", *server_args, "--price-in", "2")
        )
        assert_clean_exit(half, 2)
        assert "go together" in half.output
        prices = ("--price-in", "2", "--price-out", "10")
        priced = run_cli(*eval_args(dataset, tmp_path / "c", tmp_path / "cache", *server_args, *prices))
        assert_clean_exit(priced, 0)
    vlm = summary(tmp_path / "c")["vlm"]
    # $2 per million tokens in, $10 per million out
    assert vlm["cost_usd"] == pytest.approx((vlm["tokens_in"] * 2 + vlm["tokens_out"] * 10) / 1e6)
    assert vlm["cost_usd"] > 0
    paid = json.loads((tmp_path / "c" / "manifest.json").read_text())["paid_usd"]
    assert paid == pytest.approx(vlm["cost_usd"])


def test_call_price_prefers_the_given_prices():
    # 1000 in at $2/M + 100 out at $10/M = 0.002 + 0.001
    assert call_price_usd(VLMConfig(model=MODEL, price_in_per_mtok=2, price_out_per_mtok=10), 1000, 100) == (
        pytest.approx(0.003)
    )
    assert call_price_usd(VLMConfig(model=MODEL), 1000, 100) is None
    # gpt-4o-2024-08-06 at litellm's $2.5/M in and $10/M out: 0.0025 + 0.001
    assert call_price_usd(VLMConfig(model="openai/gpt-4o-2024-08-06"), 1000, 100) == pytest.approx(0.0035)
