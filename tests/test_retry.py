"""``eval --resume RUN --retry errors|invalid``: only the calls that failed (HTTP errors after retries) or
whose replies failed to parse are asked again, everything else replays from the cache; the summary gives
SR over all subtasks and over those without a VLM error."""

from __future__ import annotations

from _openai_server import OpenAIServer, Scripted, reply, server_error
from test_eval_e2e import (
    assert_clean_exit,
    build_dataset,
    eval_args,
    prompt_text,
    results,
    run_cli,
    scripted_vlm,
    summary,
)

MODEL = "openai/scripted-vlm"
VERIFY = "believes it has reached its navigation target"


def failing_verify(answer: Scripted):
    """The scripted VLM, but ``answer`` to every verify call but the chair's object goal: e0's table (its
    last subtask) and e1's image goal (its only one)."""

    def server(body: dict) -> Scripted:
        text = prompt_text(body)
        if VERIFY in text and "Target: a chair." not in text:
            return answer
        return scripted_vlm(body)

    return server


def test_retry_errors_sends_exactly_the_failed_calls(tmp_path):
    dataset, cache = build_dataset(tmp_path / "ds"), tmp_path / "cache"
    run = tmp_path / "run"
    with OpenAIServer(default=failing_verify(server_error())) as server:
        common = ("--model", MODEL, "--api-base", server.base_url, "--set", "vlm.backoff_s=0.01")
        first = run_cli(*eval_args(dataset, run, cache, *common, "--set", "vlm.max_retries=1"))
        assert_clean_exit(first, 1)
        rows = results(run)
        assert [r["error_source"] for r in rows] == [None, "vlm", "vlm"]
        overall = summary(run)["overall"]
        # e0's chair is verified (success within 0.25 m is not the point here: SR over 1 subtask)
        assert overall["vlm_error_subtasks"] == 2
        assert overall["sr_without_vlm_errors"] == float(rows[0]["success"])
        assert "2 subtasks ended by a VLM error" in first.output

        server.reset(default=scripted_vlm)
        again = run_cli("eval", str(dataset), "--resume", str(run), "--retry", "errors", "--quiet")
        assert_clean_exit(again, 0)
        assert server.request_count == 2  # the two verify calls, nothing else
        assert all(VERIFY in prompt_text(body) for body in server.bodies)
    rows = results(run)
    assert [r["end_reason"] for r in rows] == ["verified-target"] * 3
    assert summary(run)["overall"]["vlm_error_subtasks"] == 0


def test_retry_invalid_asks_again_only_the_replies_that_failed_to_parse(tmp_path):
    dataset, cache = build_dataset(tmp_path / "ds"), tmp_path / "cache"
    run = tmp_path / "run"
    with OpenAIServer(default=failing_verify(reply("Perhaps."))) as server:
        common = ("--model", MODEL, "--api-base", server.base_url)
        assert_clean_exit(run_cli(*eval_args(dataset, run, cache, *common)), 0)
        assert summary(run)["vlm"]["fallbacks"] >= 2  # e0's table and e1's chair: "Perhaps." then a repair

        nothing = run_cli("eval", str(dataset), "--resume", str(run), "--retry", "errors", "--quiet")
        assert_clean_exit(nothing, 0)
        server.reset(default=scripted_vlm)
        again = run_cli("eval", str(dataset), "--resume", str(run), "--retry", "invalid", "--quiet")
        assert_clean_exit(again, 0)
        # each subtask's first invalid verify is asked again and now says Yes: the subtask ends there, so
        # the later invalid verifies of its first run are not reached; every other call is a cache hit
        assert server.request_count == 2
        assert all(VERIFY in prompt_text(body) for body in server.bodies)
    assert [r["end_reason"] for r in results(run)] == ["verified-target"] * 3
    assert summary(run)["vlm"]["fallbacks"] == 0


def test_retry_needs_a_run_to_resume(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", "--retry", "errors"))
    assert_clean_exit(result, 2)
    assert "--resume RUN" in result.output
