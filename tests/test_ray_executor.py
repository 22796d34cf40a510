"""``--executor ray``: a run through a local Ray cluster (2 CPUs on this machine) matches the local run
figure by figure, its replies land in the driver's cache (a later local run sends nothing), and without
Ray the option says so in one line."""

from __future__ import annotations

import importlib.util

import pytest
import ray
from _openai_server import OpenAIServer
from test_eval_e2e import (
    assert_clean_exit,
    build_dataset,
    eval_args,
    manifest,
    one_line_error,
    results,
    run_cli,
    scripted_vlm,
    summary,
)
from test_parallel_runs import decisions

from msgnav_replay.eval import deterministic_summary

MODEL = "openai/scripted-vlm"


@pytest.fixture(scope="module")
def local_cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow  # the only test of the Ray path: CI runs it after the suite
def test_a_run_through_a_ray_cluster_matches_the_local_run(local_cluster, tmp_path):
    # Two episodes that ask no question in common: with a cold cache each run sends the same requests
    # (copies of an episode in flight at once could both pay for a reply the other is waiting for).
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=lambda body: scripted_vlm(body, delay_s=0.02)) as server:
        common = ("--model", MODEL, "--api-base", server.base_url, "--rpm", "100000")
        local, on_ray = tmp_path / "local", tmp_path / "ray"
        assert_clean_exit(run_cli(*eval_args(dataset, local, tmp_path / "cache-local", *common)), 0)
        local_requests = server.request_count
        ray_args = ("--executor", "ray", "--concurrency", "3")
        assert_clean_exit(run_cli(*eval_args(dataset, on_ray, tmp_path / "cache", *common, *ray_args)), 0)
        assert server.request_count - local_requests == local_requests  # a cold cache each: the same calls
        # The cluster's replies were written to the driver's cache: a local re-run on it sends nothing.
        before = server.request_count
        warm = tmp_path / "warm"
        assert_clean_exit(run_cli(*eval_args(dataset, warm, tmp_path / "cache", *common)), 0)
        assert server.request_count == before

    assert results(on_ray) == results(local)
    assert deterministic_summary(summary(on_ray)) == deterministic_summary(summary(local))
    assert decisions(on_ray) == decisions(local)
    # Prompt images came back to the run folder on the driver's node.
    assert sorted(p.name for p in (on_ray / "images").iterdir()) == sorted(
        p.name for p in (local / "images").iterdir()
    )
    recorded = manifest(on_ray)
    assert (recorded["executor"], recorded["concurrency"], recorded["workers"]) == ("ray", 3, 2)
    assert recorded["paid_usd"] == manifest(local)["paid_usd"] == 0.0  # the scripted model has no price
    assert summary(warm)["vlm"]["cache_hits"] == summary(warm)["vlm"]["calls"]


def test_executor_ray_without_ray_says_so_in_one_line(tmp_path, monkeypatch):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real_find_spec(name, *a)
    )
    dataset = build_dataset(tmp_path / "ds")
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", "--executor", "ray"))
    assert_clean_exit(result, 2)
    assert "pip install -e '.[ray]'" in one_line_error(result)
    assert not (tmp_path / "run").exists()
