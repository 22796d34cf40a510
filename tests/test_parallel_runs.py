"""Many episodes in flight (``--concurrency`` threads, ``--workers`` processes): how they are spread and
ordered, results identical for any N and P through a remote-style model, and a run stopped at its cost
limit that resumes to the same results without paying for any reply twice."""

from __future__ import annotations

import gc
import json
import logging
import multiprocessing
import os
import platform
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _openai_server import OpenAIServer
from eval_fakes import make_result
from test_eval_e2e import (
    FAKE_KEY,
    MODEL,
    SAFETY_NET_S,
    assert_clean_exit,
    build_dataset,
    eval_args,
    manifest,
    one_line_error,
    results,
    run_cli,
    scripted_vlm,
    start_eval,
    summary,
    wait_while_running,
)

from msgnav_replay import processes
from msgnav_replay.dataset import Episode, Goal, Subtask
from msgnav_replay.eval import EpisodeRecord, deterministic_summary
from msgnav_replay.processes import resolve_parallelism
from msgnav_replay.replay._executors import longest_first, worker_slots
from msgnav_replay.replay._logs import LOG_FORMAT, _mark_subtask, _SubtaskFormatter, replaying
from msgnav_replay.replay._run import _Tally
from msgnav_replay.replay._workers import SubtaskDone, long_lived_objects_frozen
from msgnav_replay.vlm import LedgerStatus

PRICED_MODEL = "openai/gpt-4o-2024-08-06"


@pytest.mark.parametrize(
    ("concurrency", "workers", "cores", "expected"),
    [
        (None, None, 2, (1, 1)),  # the default: one episode, in this process
        (32, None, 2, (32, 2)),  # 32 in flight on the 2 cores
        (3, None, 8, (3, 3)),  # never more processes than episodes in flight
        (None, 4, 2, (4, 4)),  # --workers alone: one episode per process, as before --concurrency
        (16, 1, 8, (16, 1)),
    ],
)
def test_parallelism_defaults(concurrency, workers, cores, expected):
    assert resolve_parallelism(concurrency, workers, cores) == expected


def test_more_workers_than_episodes_in_flight_is_refused():
    with pytest.raises(ValueError, match="--workers 4 is more than --concurrency 2"):
        resolve_parallelism(2, 4, 8)


def test_episodes_in_flight_are_split_evenly_over_the_workers():
    assert worker_slots(8, 3) == [3, 3, 2]  # 8 = 3 + 3 + 2
    assert worker_slots(32, 2) == [16, 16]
    assert worker_slots(1, 1) == [1]


NEEDS_FORKSERVER = pytest.mark.skipif(
    "forkserver" not in multiprocessing.get_all_start_methods(), reason="workers are spawned here"
)


PROBE = """
import sys
from msgnav_replay.processes import WORKER_MODULE, start_worker_server, worker_context

def probe(answers, names):
    answers.put([name in sys.modules for name in names])

if __name__ == "__main__":
    remote = sys.argv[1] == "remote"
    start_worker_server(2, 2, remote_model=remote)
    context = worker_context(remote_model=remote)
    answers = context.Queue()
    process = context.Process(target=probe, args=(answers, (WORKER_MODULE, "litellm", "msgnav_replay.vlm")))
    process.start()
    print(context.get_start_method(), answers.get(), flush=True)
    process.join()
"""


@NEEDS_FORKSERVER
@pytest.mark.parametrize(("model", "litellm"), [("remote", True), ("local", False)])
def test_worker_processes_start_with_the_worker_modules_and_litellm_only_for_a_remote_model(
    tmp_path, model, litellm
):
    # a fresh process: a forkserver keeps the modules it was started with, whichever test started it
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    ran = subprocess.run(
        [sys.executable, str(script), model], capture_output=True, text=True, timeout=SAFETY_NET_S
    )
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.split("\n")[0] == f"forkserver [True, {litellm}, True]"


@NEEDS_FORKSERVER
@pytest.mark.parametrize(
    ("concurrency", "workers", "cores", "started"),
    [(8, None, 2, True), (8, None, 1, False), (None, None, 2, False), (None, 3, 1, True), (2, 4, 8, False)],
)
def test_the_worker_server_starts_only_for_a_run_with_worker_processes(
    monkeypatch, concurrency, workers, cores, started
):
    calls = []
    monkeypatch.setattr(processes, "available_cores", lambda: cores)
    monkeypatch.setattr(processes.forkserver, "ensure_running", lambda: calls.append(1))
    processes.start_worker_server(concurrency, workers)
    assert calls == ([1] if started else [])


def test_a_run_freezes_what_is_alive_at_its_start_and_unfreezes_it_after():
    assert gc.get_freeze_count() == 0
    with long_lived_objects_frozen():
        assert gc.get_freeze_count() > 0  # out of the collector's sight during the run
    assert gc.get_freeze_count() == 0  # a driver that lives on collects them again


def subtask(route: tuple[int, ...] | None) -> Subtask:
    return Subtask(
        goal=Goal(type="object", category="chair"), target_ids=(1,), viewpoints=np.zeros((1, 3)), route=route
    )


FRAME_MASKS = """
import resource, sys
import numpy as np
from msgnav_replay.processes import keep_freed_memory

kept = keep_freed_memory() if sys.argv[1] == "kept" else False


def frame():
    masks = [np.ones((480, 640), dtype=bool) for _ in range(12)]  # a frame's detection masks, alive at once
    return sum(int(m[0, 0]) for m in masks)


frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    frame()
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's allocator settings")
def test_a_worker_reuses_frame_sized_memory_instead_of_faulting_it_in_again():
    def page_faults(allocator: str) -> tuple[str, int]:
        done = subprocess.run([sys.executable, "-c", FRAME_MASKS, allocator], capture_output=True, text=True)
        kept, faults = done.stdout.split()
        return kept, int(faults)

    # glibc's defaults give the masks' pages back and fault them in again at every frame (about 43,000
    # faults for 50 frames of twelve 300 KB masks); kept, the memory is reused
    assert page_faults("default")[1] > 50 * 12 * 10
    assert page_faults("kept") == ("True", 0)


def test_the_longest_episodes_start_first_ties_in_run_order():
    episodes = [
        Episode("short", "s0", 0, (subtask((0, 1)),)),  # 2 stations
        Episode("long", "s0", 0, (subtask((0, 1, 2)), subtask((2, 3)))),  # 5 stations
        Episode("no-route", "s0", 0, (subtask(None), subtask(None))),  # 1 + 1
        Episode("short-too", "s0", 0, (subtask((4, 5)),)),  # 2
    ]
    assert [e.episode_id for e in longest_first(episodes, "route")] == [
        "long",
        "short",
        "no-route",
        "short-too",
    ]
    # explore mode knows no routes: by subtasks
    assert [e.episode_id for e in longest_first(episodes, "explore")] == [
        "long",
        "no-route",
        "short",
        "short-too",
    ]


def test_the_progress_bar_counts_each_subtask_as_it_finishes_and_its_episode_once():
    tally = _Tally(episodes_total=2, episodes_done=0)
    tally.add_subtask(SubtaskDone("e0", success=True))
    tally.add_subtask(SubtaskDone("e0", success=False))
    assert (tally.subtasks, tally.successes) == (2, 1)
    results = [make_result("e0", index, "object", None, 1.0, 1.0) for index in range(3)]
    results[2] = make_result("e0", 2, "object", 0.1, 1.0, 1.0)  # within 1 m: a success
    record = EpisodeRecord(episode_id="e0", scene="s0", results=results)
    assert tally.add(record) == 1  # the bar moves on by the one subtask not counted yet
    # SR so far: 2 successes (the first counted live, the third from the record) of 3 subtasks
    assert (tally.subtasks, tally.successes, tally.episodes_done) == (3, 2, 1)
    assert "episodes 1/2 SR 0.67" in tally.describe(LedgerStatus(0.0, 0, 0, None))


def test_a_log_record_made_during_a_subtask_names_its_episode_and_subtask():
    formatter = _SubtaskFormatter(LOG_FORMAT)
    record = logging.LogRecord(
        "msgnav_replay.navigation", logging.WARNING, __file__, 1, "no viewpoint", (), None
    )
    assert formatter.format(record) == "WARNING msgnav_replay.navigation: no viewpoint"
    with replaying("s0-e3", 2):
        made_during = logging.LogRecord(
            "msgnav_replay.navigation", logging.WARNING, __file__, 1, "no viewpoint", (), None
        )
        assert _mark_subtask(made_during)  # a worker's queue handler marks it before pickling
    assert (
        formatter.format(made_during)
        == "WARNING [episode s0-e3 subtask 2] msgnav_replay.navigation: no viewpoint"
    )


def test_the_progress_bar_shows_the_money_paid_so_far():
    tally = _Tally(episodes_total=4, episodes_done=1)
    status = LedgerStatus(paid_usd=0.01234, in_flight=3, requests=7, stopped=None)
    assert tally.describe(status).endswith("cost $0.0000 paid $0.0123")


# ------------------------------------------------------------------------------------------------ runs
def decisions(run: Path) -> list[dict]:
    """decisions.jsonl without its wall-clock field."""
    lines = (run / "decisions.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "latency_s"} for line in lines]


@pytest.fixture(scope="module")
def parallel_runs(tmp_path_factory) -> Path:
    """The tiny dataset's episodes three times over (6 episodes) through a scripted OpenAI-compatible
    server answering after 20 ms, cache off: one at a time, 4 in flight in this process (threads), and 4
    in flight over 2 processes under request limits high enough never to wait."""
    root = tmp_path_factory.mktemp("parallel")
    dataset = build_dataset(root / "ds", copies=3)
    with OpenAIServer(default=lambda body: scripted_vlm(body, delay_s=0.02)) as server:
        common = ("--model", "openai/scripted-vlm", "--api-base", server.base_url, "--cache", "off")
        for name, extra in (
            ("sequential", ()),
            ("threads", ("--concurrency", "4", "--workers", "1")),
            ("processes", ("--concurrency", "4", "--workers", "2", "--rpm", "100000", "--tpm", "100000000")),
        ):
            assert_clean_exit(run_cli(*eval_args(dataset, root / name, root / "cache", *common, *extra)), 0)
    return root


def test_results_are_identical_for_any_number_in_flight_and_of_processes(parallel_runs):
    reference = parallel_runs / "sequential"
    assert len(results(reference)) == 9 and sum(r["vlm_requests"] for r in results(reference)) > 0
    for name in ("threads", "processes"):
        run = parallel_runs / name
        assert results(run) == results(reference), name
        assert deterministic_summary(summary(run)) == deterministic_summary(summary(reference)), name
        assert decisions(run) == decisions(reference), name
    assert (
        manifest(parallel_runs / "threads")["concurrency"],
        manifest(parallel_runs / "threads")["workers"],
    ) == (4, 1)
    recorded = manifest(parallel_runs / "processes")
    assert (recorded["concurrency"], recorded["workers"]) == (4, 2)
    assert recorded["limits"] == {"rpm": 100000, "tpm": 100000000, "max_cost_usd": None}


def test_a_run_stopped_at_its_cost_limit_resumes_without_paying_twice(tmp_path):
    dataset = build_dataset(tmp_path / "ds", copies=2)  # 4 episodes
    with OpenAIServer(default=scripted_vlm) as server:
        common = ("--model", PRICED_MODEL, "--api-base", server.base_url)
        reference = tmp_path / "reference"
        assert_clean_exit(run_cli(*eval_args(dataset, reference, tmp_path / "cache-ref", *common)), 0)
        reference_requests = server.request_count
        paid_in_full = manifest(reference)["paid_usd"]
        assert paid_in_full > 0

        run, cache = tmp_path / "run", tmp_path / "cache"
        budget = 0.75 * paid_in_full  # each estimate counts max_tokens in full: a few requests pass
        stopped = run_cli(*eval_args(dataset, run, cache, *common, "--max-cost", str(budget)))
        assert_clean_exit(stopped, 3)
        line = stopped.stderr.strip().splitlines()[-1]
        assert (
            line.startswith("stopped: the next request would take the cost to") and f"--resume {run}" in line
        )
        recorded = manifest(run)
        assert recorded["status"] == "stopped" and "past --max-cost" in recorded["stop_reason"]
        assert 0 < recorded["paid_usd"] <= budget
        sent_before_stop = server.request_count - reference_requests
        assert 0 < sent_before_stop < reference_requests
        written = len(list((run / "episodes").glob("*.json")))
        assert written < 4

        resumed = run_cli("eval", str(dataset), "--resume", str(run), "--quiet")
        assert_clean_exit(resumed, 0)
        # Every reply paid before the stop came from the cache: together, exactly the reference's requests.
        sent_on_resume = server.request_count - reference_requests - sent_before_stop
        assert sent_before_stop + sent_on_resume == reference_requests
        assert manifest(run)["paid_usd"] == pytest.approx(paid_in_full)

    assert manifest(run)["status"] == "done"
    counters = ("vlm_requests", "cache_hits")
    assert results(run, drop=counters) == results(reference, drop=counters)


def test_max_cost_needs_a_priced_model_and_workers_need_episodes(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    result = run_cli(
        *eval_args(
            dataset, tmp_path / "run", tmp_path / "cache", "--model", "openai/unpriced", "--max-cost", "1"
        )
    )
    assert_clean_exit(result, 2)
    assert "no price for model 'openai/unpriced'" in one_line_error(result)
    too_many = run_cli(
        *eval_args(dataset, tmp_path / "run", tmp_path / "cache", "--concurrency", "2", "--workers", "3")
    )
    assert_clean_exit(too_many, 2)
    assert "--workers 3 is more than --concurrency 2" in one_line_error(too_many)
    assert not (tmp_path / "run").exists()


def test_a_killed_driver_takes_its_worker_processes_with_it(tmp_path):
    # 6 episodes, 4 in flight on 2 processes, every reply after 0.5 s: an episode takes seconds. Killed
    # (SIGKILL: no cleanup runs) while all 4 are in progress, the driver leaves no process behind: its
    # output reaches end of file, which it does only once every process holding it (the forkserver, the
    # worker) has ended.
    dataset = build_dataset(tmp_path / "ds", copies=3)
    env = {**os.environ, "OPENAI_API_KEY": FAKE_KEY}
    with OpenAIServer(default=lambda body: scripted_vlm(body, 0.5)) as server:
        options = ("--model", MODEL, "--api-base", server.base_url, "--cache", "off")
        parallel = ("--concurrency", "4", "--workers", "2")
        process = start_eval(
            *eval_args(dataset, tmp_path / "run", tmp_path / "cache", *options, *parallel), env=env
        )
        wait_while_running(process, lambda: server.request_count >= 12, "12 requests")
        process.send_signal(signal.SIGKILL)
        try:
            process.communicate(timeout=SAFETY_NET_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"a worker process outlived its killed driver by {SAFETY_NET_S:.0f} s")
