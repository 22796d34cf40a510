"""``eval --epochs N``: each epoch samples its own replies (the epoch in the cache key from 1 on, epoch 0's
keys those of a run without repeats), so N epochs cost N times the requests cold and none warm, and the run
reports each epoch's figures with their mean, standard deviation and interval."""

from __future__ import annotations

import json

import pytest
from _openai_server import OpenAIServer
from test_eval_e2e import assert_clean_exit, build_dataset, eval_args, run_cli, scripted_vlm, summary

from msgnav_replay.eval import across_epochs
from msgnav_replay.vlm import reply_cache_key

MODEL = "openai/scripted-vlm"


def test_epoch_0_keys_are_those_of_a_run_without_repeats():
    material = {"model": "m", "api_base": None, "parameters": {}, "messages": [], "local_context": None}
    assert reply_cache_key(**material) == reply_cache_key(**material, epoch=0)
    keys = {reply_cache_key(**material, epoch=k) for k in range(3)}
    assert len(keys) == 3


def test_across_epochs_mean_std_and_t_interval():
    # values 0.2, 0.4, 0.6: mean 0.4, s = sqrt(((0.2)^2 + 0 + (0.2)^2) / 2) = 0.2,
    # t_{0.975, 2} = 4.3027: half width 4.3027 * 0.2 / sqrt(3) = 0.49683
    figures = across_epochs([0.2, 0.4, 0.6])
    assert figures["mean"] == pytest.approx(0.4) and figures["std"] == pytest.approx(0.2)
    assert figures["interval"] == pytest.approx([0.4 - 0.49683, 0.4 + 0.49683], abs=1e-4)
    assert across_epochs([0.5]) == {
        "epochs": 1,
        "mean": 0.5,
        "std": None,
        "interval": None,
        "confidence": 0.95,
    }


def test_three_epochs_cost_three_times_the_requests_cold_and_none_warm(tmp_path):
    dataset, cache = build_dataset(tmp_path / "ds"), tmp_path / "cache"
    with OpenAIServer(default=scripted_vlm) as server:
        common = ("--model", MODEL, "--api-base", server.base_url)
        assert_clean_exit(run_cli(*eval_args(dataset, tmp_path / "one", cache, *common)), 0)
        single = server.request_count
        server.reset()
        cold = run_cli(*eval_args(dataset, tmp_path / "cold", cache, *common, "--epochs", "3"))
        assert_clean_exit(cold, 0)
        # epoch 0 is the single run's keys, all cached: the two new epochs ask everything
        assert server.request_count == 2 * single
        server.reset()
        fresh = run_cli(
            *eval_args(dataset, tmp_path / "fresh", tmp_path / "cache2", *common, "--epochs", "3")
        )
        assert_clean_exit(fresh, 0)
        assert server.request_count == 3 * single
        server.reset()
        warm = run_cli(*eval_args(dataset, tmp_path / "warm", tmp_path / "cache2", *common, "--epochs", "3"))
        assert_clean_exit(warm, 0)
        assert server.request_count == 0
    report = json.loads((tmp_path / "warm" / "epochs.json").read_text())
    assert [e["epoch"] for e in report["epochs"]] == [0, 1, 2]
    for epoch in (1, 2):
        assert summary(tmp_path / "warm" / "epochs" / str(epoch))["vlm"]["requests"] == 0
    srs = [e["sr"] for e in report["epochs"]]
    assert srs == [summary(tmp_path / "warm")["overall"]["sr"]] * 3  # temperature 0: the same answers
    assert report["across"]["sr"]["mean"] == pytest.approx(srs[0]) and report["across"]["sr"]["std"] == 0.0
    assert "SR over 3 epochs: mean" in warm.output and "epoch 2" in warm.output
