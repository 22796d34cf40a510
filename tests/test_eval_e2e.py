"""End to end: ``msgnav-replay eval`` on the hand-made tiny dataset, through a local OpenAI-compatible server
(faults, secrets, a warm re-run that sends nothing), with the embedded local provider (determinism, any
number of workers, SPL <= SR, nav-graph moves), killed and resumed, and on bad input."""

from __future__ import annotations

import html
import json
import logging
import os
import re
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from _openai_server import OpenAIServer, Scripted, free_port, rate_limited, reply, server_error
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.dataset import Dataset
from msgnav_replay.eval import deterministic_summary, deterministic_table

# The tiny dataset draws objects as 5x5 patches: small masks, few points per detection.
DETECT_SMALL = (
    "--set",
    "perception.min_mask_pixels=4",
    "--set",
    "graph.dbscan_min_points=2",
    "--set",
    "graph.min_points=2",
)
MODEL = "openai/scripted-vlm"
FAKE_KEY = "sk-test-secret"
COUNTERS = ("vlm_requests", "cache_hits")
"""Result columns that depend on what the cache held before the run, not on the replay."""
RUN_FILES = ("manifest.json", "results.parquet", "decisions.jsonl", "summary.json", "report.html")
VENV_BIN = Path(sys.executable).parent


def build_dataset(root: Path, *, copies: int = 1, success_distance: float | None = None) -> Path:
    """The tiny dataset; ``copies`` > 1 repeats its episodes under new ids (``<id>-c<k>``)."""
    write_tiny_dataset(root)
    if copies > 1:
        lines = (root / "episodes.jsonl").read_text().splitlines()
        episodes = [json.loads(line) for line in lines]
        copied = [{**e, "episode_id": f"{e['episode_id']}-c{k}"} for k in range(copies) for e in episodes]
        (root / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in copied))
    if success_distance is not None:
        info = json.loads((root / "dataset.json").read_text())
        info["success_distance"] = success_distance
        (root / "dataset.json").write_text(json.dumps(info))
    return root


def prompt_text(body: dict) -> str:
    """The text of the first user message (the rendered template; repairs come after it)."""
    content = body["messages"][0]["content"]
    return content if isinstance(content, str) else "".join(p.get("text", "") for p in content)


def scripted_vlm(body: dict, delay_s: float = 0.0) -> Scripted:
    """A competent VLM: KSS keeps every object; find_target names the listed object of the target's category
    (the first of chair/table the target line mentions, else chair: the tiny image goal shows the chair)
    or continues; verify says Yes; explore takes the first frontier."""
    text = prompt_text(body)
    if "Select the objects that are most informative" in text:
        return reply("\n".join(re.findall(r"^(\d+): ", text, re.M)) or "none", delay_s=delay_s)
    if "do these observations show the target" in text:
        return reply("Yes", delay_s=delay_s)
    if "has the target been found" in text:
        target = re.search(r"^Target: (.*)$", text, re.M).group(1)
        mentioned = sorted((target.find(c), c) for c in ("chair", "table") if c in target)
        category = mentioned[0][1] if mentioned else "chair"
        listed = [i for i, c in re.findall(r"^Object (\d+): (\w+)", text, re.M) if c == category]
        return reply(f"Object {listed[0]}" if listed else "Continue Exploration", delay_s=delay_s)
    frontiers = re.findall(r"^Image \d+: Frontier (\d+)", text, re.M)
    return reply(f"Frontier {frontiers[0] if frontiers else 1}", delay_s=delay_s)


def run_cli(*args: str, env: dict | None = None):
    """``msgnav-replay ARGS`` in this process (imports and loaded models are shared between tests)."""
    return CliRunner(env=env).invoke(main, list(args), catch_exceptions=True)


def eval_args(dataset: Path, out: Path, cache: Path, *extra: str) -> list[str]:
    return [
        "eval",
        str(dataset),
        "--out",
        str(out),
        "--cache-dir",
        str(cache),
        "--quiet",
        *DETECT_SMALL,
        *extra,
    ]


def results(run: Path, drop: tuple[str, ...] = ()) -> list[dict]:
    table = deterministic_table(pq.read_table(run / "results.parquet"))
    return table.drop_columns([c for c in drop if c in table.column_names]).to_pylist()


def summary(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


def manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def differences(a, b, path: str = "") -> set[str]:
    """Dotted paths where two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return set().union(*(differences(a.get(k), b.get(k), f"{path}.{k}".lstrip(".")) for k in a | b))
    return set() if a == b else {path}


def assert_clean_exit(result, code: int) -> None:
    """Exit ``code`` by sys.exit (no exception escaped to the user)."""
    assert result.exit_code == code, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception


# ------------------------------------------------------------------------------------------------ server
def test_openai_server_run_faults_secrets_and_warm_rerun(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    dataset = build_dataset(tmp_path / "ds")
    cache = tmp_path / "cache"
    with OpenAIServer(script=[rate_limited(), reply("I am not sure yet.")], default=scripted_vlm) as server:
        server_args = ("--model", MODEL, "--api-base", server.base_url, "--set", "vlm.backoff_s=0.01")
        first = run_cli(*eval_args(dataset, tmp_path / "run1", cache, *server_args))
        assert_clean_exit(first, 0)
        cold_requests = server.request_count
        second = run_cli(*eval_args(dataset, tmp_path / "run2", cache, *server_args))
        assert_clean_exit(second, 0)
        assert server.request_count == cold_requests, "the warm re-run sent requests"

    run1, run2 = tmp_path / "run1", tmp_path / "run2"
    for run in (run1, run2):
        for name in RUN_FILES:
            assert (run / name).is_file(), name
        assert manifest(run)["status"] == "done"
        for path in run.rglob("*"):
            if path.is_file():
                assert FAKE_KEY.encode() not in path.read_bytes(), path

    rows = results(run1)
    # The first request (e0's first kss_select) got a 429 then the unusable reply, then one repair.
    first_decision = json.loads((run1 / "decisions.jsonl").read_text().splitlines()[0])
    assert first_decision["template"] == "kss_select"
    assert first_decision["requests"] == 3  # 429, retry, repair
    assert first_decision["raw_reply"].startswith("I am not sure yet.\n[repair]\n")
    assert first_decision["valid"] is True
    assert rows[0]["invalid_answers"] == 1 and rows[0]["repairs"] == 1
    assert sum(r["invalid_answers"] for r in rows) == 1
    assert summary(run1)["vlm"]["invalid_answers"] == 1
    # requests = calls + 1 retry + 1 repair - calls answered by the cache within the run
    calls = sum(r["vlm_calls"] for r in rows)
    hits = sum(r["cache_hits"] for r in rows)
    assert sum(r["vlm_requests"] for r in rows) == cold_requests == calls + 2 - hits
    # The scripted VLM finds the chair (object goal) and the table (description goal).
    assert [r["target_chosen"] for r in rows] == [True, True, True]

    warm = results(run2)
    assert results(run1, drop=COUNTERS) == results(run2, drop=COUNTERS)
    assert all(r["vlm_requests"] == 0 for r in warm)
    assert [r["cache_hits"] for r in warm] == [r["vlm_calls"] for r in rows]
    s1, s2 = summary(run1), summary(run2)
    assert differences(deterministic_summary(s1), deterministic_summary(s2)) == {
        "vlm.requests",
        "vlm.cache_hits",
    }
    assert s2["vlm"]["requests"] == 0 and s1["vlm"]["requests"] == cold_requests


# ------------------------------------------------------------------------------------------------ local
@pytest.fixture(scope="module")
def local_runs(tmp_path_factory) -> tuple[Path, Path]:
    """local/semantic on the tiny dataset (success within 1 m, so some subtasks succeed): a cold run ``a``,
    a warm re-run ``b`` and a warm run ``w2`` with two worker processes, all on one cache."""
    root = tmp_path_factory.mktemp("local")
    dataset = build_dataset(root / "ds", success_distance=1.0)
    for name, extra in (("a", ()), ("b", ()), ("w2", ("--workers", "2"))):
        assert_clean_exit(run_cli(*eval_args(dataset, root / name, root / "cache", *extra)), 0)
    return dataset, root


def test_local_provider_runs_are_deterministic_for_any_worker_count(local_runs):
    _, root = local_runs
    a, b, w2 = (root / name for name in ("a", "b", "w2"))
    assert summary(a)["vlm"]["requests"] > 0 and summary(b)["vlm"]["requests"] == 0
    assert results(a, drop=COUNTERS) == results(b, drop=COUNTERS)
    assert differences(deterministic_summary(summary(a)), deterministic_summary(summary(b))) <= {
        "vlm.requests",
        "vlm.cache_hits",
    }
    # b and w2 both ran from the warm cache: identical in every column but the wall time.
    assert results(b) == results(w2)
    assert deterministic_summary(summary(b)) == deterministic_summary(summary(w2))
    assert manifest(w2)["workers"] == 2 and manifest(w2)["status"] == "done"


def test_spl_at_most_sr_and_every_move_is_a_nav_graph_edge(local_runs):
    dataset_path, root = local_runs
    figures = summary(root / "a")
    assert figures["overall"]["sr"] > 0  # the check below is not vacuous
    for part in [figures["overall"], *figures["by_goal_type"].values()]:
        assert part["spl"] <= part["sr"] + 1e-12
    rows = results(root / "a")
    assert all(r["spl"] <= float(r["success"]) for r in rows)

    scene = Dataset(dataset_path).scene("tiny0")
    station_at = {tuple(np.round(s.position, 9)): i for i, s in scene.stations.items()}
    moves = 0
    episodes = {e.episode_id: e for e in Dataset(dataset_path).episodes}
    for episode_file in sorted((root / "a" / "episodes").glob("*.json")):
        record = json.loads(episode_file.read_text())
        episode = episodes[record["episode_id"]]
        previous_end = episode.start_station
        for subtask, trace in zip(episode.subtasks, record["traces"], strict=True):
            # The path is the stations walked, then the last-mile leg (it bends at nav-map corners, never at a
            # station).
            stations = []
            for point in trace["path"]:
                station = station_at.get(tuple(np.round(point, 9)))
                if station is None:
                    break
                stations.append(station)
            # Route mode starts a subtask at its recorded route's first station (EpisodeReplay.subtask_start).
            assert stations[0] == (subtask.route[0] if subtask.route else previous_end)
            assert [s["station_id"] for s in trace["steps"]] == stations
            for here, there in zip(stations, stations[1:], strict=False):
                assert there in scene.stations[here].neighbors, (record["episode_id"], here, there)
                moves += 1
            leg = np.asarray(trace["path"][len(stations) :]).reshape(-1, 3)
            assert in_navigable_region(scene.navmap, leg).all()
            previous_end = stations[-1]
    assert moves > 0, "no move was checked"


def in_navigable_region(navmap, points: np.ndarray) -> np.ndarray:
    """bool [N]: each floor point lies on a navigable cell or on the edge or corner of one (a leg bends at
    the corners of the navigable region)."""
    inside = np.zeros(len(points), dtype=bool)
    for dx in (-1e-9, 1e-9):
        for dz in (-1e-9, 1e-9):
            inside |= navmap.is_navigable(points[:, [0, 2]] + [dx, dz])
    return inside


# ------------------------------------------------------------------------------------------------ resume
def episode_files(run: Path) -> list[Path]:
    return sorted((run / "episodes").glob("*.json"))


def start_eval(*args: str, env: dict) -> subprocess.Popen:
    """The command in a subprocess that takes Ctrl-C as a terminal would deliver it. A shell that runs the
    tests in the background (as CI may) starts them with SIGINT ignored, which the child would inherit."""
    return subprocess.Popen(
        [str(VENV_BIN / "msgnav-replay"), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


SAFETY_NET_S = 600.0
"""How long a test waits for an event before it calls the process hung: far beyond any wait on a loaded
machine, so that only a process that will never get there reaches it (the tests wait on events, never on
a deadline)."""


def wait_while_running(process: subprocess.Popen, happened: Callable[[], bool], event: str) -> None:
    """Poll until ``happened()``; the process must still be going (else its output is the failure)."""
    give_up = time.monotonic() + SAFETY_NET_S
    while not happened():
        assert process.poll() is None, f"eval ended before {event}: {process.communicate()}"
        assert time.monotonic() < give_up, f"eval hung: no {event} in {SAFETY_NET_S:.0f} s"
        time.sleep(0.01)


def wait_for_episodes(process: subprocess.Popen, run: Path, count: int) -> None:
    """Wait until ``run`` holds ``count`` episode files (the run must still be going)."""
    wait_while_running(process, lambda: len(episode_files(run)) >= count, f"{count} episode file(s)")


def test_interrupt_kill_and_resume_equal_an_uninterrupted_run(tmp_path):
    dataset = build_dataset(tmp_path / "ds", copies=3)  # 6 episodes
    delay = {"s": 0.0}
    env = {**os.environ, "OPENAI_API_KEY": FAKE_KEY}
    with OpenAIServer(default=lambda body: scripted_vlm(body, delay["s"])) as server:
        common = ("--model", MODEL, "--api-base", server.base_url, "--cache", "off")
        reference = tmp_path / "reference"
        assert_clean_exit(run_cli(*eval_args(dataset, reference, tmp_path / "cache", *common)), 0)
        calls_of = {}
        for row in results(reference):
            calls_of[row["episode_id"]] = calls_of.get(row["episode_id"], 0) + row["vlm_requests"]

        delay["s"] = 0.1  # each episode now takes about a second
        run = tmp_path / "run"
        process = start_eval(*eval_args(dataset, run, tmp_path / "cache", *common), env=env)
        wait_for_episodes(process, run, 1)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=SAFETY_NET_S)
        assert process.returncode == 130, stderr
        assert "Traceback" not in stderr and f"--resume {run}" in stderr
        assert manifest(run)["status"] == "interrupted"

        process = start_eval("eval", str(dataset), "--resume", str(run), "--quiet", env=env)
        after_interrupt = len(episode_files(run))
        wait_for_episodes(process, run, after_interrupt + 1)
        process.send_signal(signal.SIGKILL)
        process.communicate(timeout=SAFETY_NET_S)
        assert manifest(run)["status"] == "running"  # a killed run could not say otherwise
        done = {p.stem for p in episode_files(run)}
        assert 2 <= len(done) < 6

        delay["s"] = 0.0
        before = server.request_count
        resumed = run_cli("eval", str(dataset), "--resume", str(run), "--quiet")
        assert_clean_exit(resumed, 0)
        # Only the episodes not written before the kill were replayed.
        assert server.request_count - before == sum(n for e, n in calls_of.items() if e not in done)

    assert manifest(run)["status"] == "done"
    rows = results(run)
    keys = [(r["episode_id"], r["subtask_index"]) for r in rows]
    assert len(keys) == len(set(keys)) == 9
    assert rows == results(reference)
    assert deterministic_summary(summary(run)) == deterministic_summary(summary(reference))
    for path in run.rglob("*"):
        assert not path.name.endswith(".tmp")
        if path.is_file():
            assert FAKE_KEY.encode() not in path.read_bytes(), path


# ------------------------------------------------------------------------------------------------ bad input
def one_line_error(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


def test_bad_input_exits_2_with_one_line_naming_the_problem(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    missing = tmp_path / "no-such-dataset"
    cases = [
        (eval_args(missing, tmp_path / "r1", tmp_path / "cache"), str(missing)),
        (eval_args(dataset, tmp_path / "r2", tmp_path / "cache", "--episodes", "tiny0-e0,nope"), "nope"),
        (eval_args(dataset, tmp_path / "r3", tmp_path / "cache", "--set", "vvd.radius=1"), "vvd.radius"),
        (
            eval_args(dataset, tmp_path / "r4", tmp_path / "cache", "--set", "vvd.num_angles=many"),
            "vvd.num_angles",
        ),
    ]
    for args, named in cases:
        result = run_cli(*args)
        assert_clean_exit(result, 2)
        assert named in one_line_error(result)
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()


def test_an_existing_run_is_kept_unless_overwrite_is_asked(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    args = eval_args(dataset, tmp_path / "run", tmp_path / "cache", "--episodes", "tiny0-e0")
    assert_clean_exit(run_cli(*args), 0)
    (tmp_path / "run" / "note.txt").write_text("kept until --overwrite")
    again = run_cli(*args)
    assert_clean_exit(again, 2)
    assert "already holds a run" in one_line_error(again) and (tmp_path / "run" / "note.txt").exists()
    assert_clean_exit(run_cli(*args, "--overwrite"), 0)
    assert not (tmp_path / "run" / "note.txt").exists() and manifest(tmp_path / "run")["status"] == "done"


def test_vlm_failures_are_recorded_and_the_run_goes_on_unless_fail_fast(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=server_error()) as server:
        common = (
            "--model",
            MODEL,
            "--api-base",
            server.base_url,
            "--set",
            "vlm.max_retries=1",
            "--set",
            "vlm.backoff_s=0.01",
        )
        result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *common))
        assert_clean_exit(result, 1)
        assert "failed episodes: tiny0-e0, tiny0-e1" in result.stderr
        requests = server.request_count
        rows = results(tmp_path / "run")
        assert len(rows) == 3
        # Each subtask fails at its first call (kss_select), after one retry: two requests per subtask.
        assert requests == 2 * len(rows)
        for row in rows:
            assert row["end_reason"] == "error"
            assert "kss_select" in row["error"] and "500" in row["error"], row["error"]
            assert row["failure"] == "vlm_error" and row["error_source"] == "vlm"
        assert summary(tmp_path / "run")["failures"]["vlm_error"] == 3
        assert summary(tmp_path / "run")["failed_episodes"] == ["tiny0-e0", "tiny0-e1"]
        assert manifest(tmp_path / "run")["status"] == "failed"
        for path in (tmp_path / "run").rglob("*"):
            if path.is_file():
                assert FAKE_KEY.encode() not in path.read_bytes(), path
        # Each failure is logged as one line, without a traceback.
        failures = [r for r in caplog.records if r.levelno >= logging.ERROR]
        assert len(failures) == 3 and not any(r.exc_info for r in failures)

        # The provider is back: --resume retries the failed episodes.
        server.reset(default=scripted_vlm)
        resumed = run_cli("eval", str(dataset), "--resume", str(tmp_path / "run"), "--quiet")
        assert_clean_exit(resumed, 0)
        assert all(r["error"] is None for r in results(tmp_path / "run"))
        assert summary(tmp_path / "run")["failed_episodes"] == []
        assert manifest(tmp_path / "run")["status"] == "done"

        # Only find_target fails: the kss_select call answered before it is still recorded (and paid for).
        server.reset(
            default=lambda body: (
                server_error() if "has the target been found" in prompt_text(body) else scripted_vlm(body)
            )
        )
        partial = run_cli(*eval_args(dataset, tmp_path / "partial", tmp_path / "cache-partial", *common))
        assert_clean_exit(partial, 1)
        for row in results(tmp_path / "partial"):
            assert "find_target" in row["error"] and row["vlm_calls_by_template"] == [("kss_select", 1)]
            # 1 answered kss_select request + the failed find_target's 2 attempts (max_retries=1)
            assert row["vlm_requests"] == 3 and row["tokens_in"] > 0
        decisions = (tmp_path / "partial" / "decisions.jsonl").read_text().splitlines()
        assert [json.loads(line)["template"] for line in decisions] == ["kss_select"] * 3

        server.reset(default=server_error())
        fast_run = tmp_path / "fast"
        fast = run_cli(*eval_args(dataset, fast_run, tmp_path / "cache-fast", "--fail-fast", *common))
        assert_clean_exit(fast, 1)
        # The retry warning is shown above it; the error is the last line.
        assert "retry 1/1" in fast.stderr and "tiny0-e0" in fast.stderr.strip().splitlines()[-1]
        assert "kss_select" in fast.stderr
        assert server.request_count == 2  # stopped at the first failed call
        assert episode_files(fast_run) == []
        assert manifest(fast_run)["status"] == "failed"


def test_read_only_cache_miss_stops_the_run_with_exit_4_naming_the_template_and_station(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "empty-cache", "--cache", "read-only"))
    assert_clean_exit(result, 4)
    line = one_line_error(result)
    assert "read-only" in line and "'kss_select'" in line and "station 0" in line, line
    assert manifest(tmp_path / "run")["status"] == "failed" and episode_files(tmp_path / "run") == []


def test_cache_prune_keep_run_keeps_exactly_what_a_read_only_rerun_needs(tmp_path):
    dataset, cache = build_dataset(tmp_path / "ds"), tmp_path / "cache"
    assert_clean_exit(run_cli(*eval_args(dataset, tmp_path / "oracle", cache, "--model", "local/oracle")), 0)
    assert_clean_exit(run_cli(*eval_args(dataset, tmp_path / "semantic", cache)), 0)
    used = {
        key
        for line in (tmp_path / "oracle" / "decisions.jsonl").read_text().splitlines()
        for key in json.loads(line)["cache_keys"]
    }
    assert used  # every call recorded the keys of its replies
    pruned = run_cli("cache", "prune", "--cache-dir", str(cache), "--keep-run", str(tmp_path / "oracle"))
    assert_clean_exit(pruned, 0)
    assert f"kept the {len(used)} entries of 1 run(s)" in pruned.output
    stats = run_cli("cache", "stats", "--cache-dir", str(cache), "--json")
    assert json.loads(stats.output)["entries"] == len(used)
    # The oracle run replays from the pruned cache without a miss; the semantic run's replies are gone.
    read_only = ("--model", "local/oracle", "--cache", "read-only")
    again = run_cli(*eval_args(dataset, tmp_path / "again", cache, *read_only))
    assert_clean_exit(again, 0)
    assert results(tmp_path / "again", COUNTERS) == results(tmp_path / "oracle", COUNTERS)
    gone = run_cli(*eval_args(dataset, tmp_path / "gone", cache, "--cache", "read-only"))
    assert_clean_exit(gone, 4)
    missing = run_cli("cache", "prune", "--cache-dir", str(cache), "--keep-run", str(tmp_path / "ds"))
    assert missing.exit_code == 1 and "no recorded VLM calls" in missing.output


# ------------------------------------------------------------------------------------- failing fast
@pytest.mark.parametrize(
    "model_args, named",
    [
        (("--model", "openai/gpt-4o-2024-08-06"), "$OPENAI_API_KEY is not set"),
        (("--model", "nosuchprovider/x"), "no provider 'nosuchprovider'"),
        (("--model", MODEL, "--api-base", "REFUSED"), "refused the connection"),
        (("--model", "local/nosuch"), "no local provider 'local/nosuch'"),
    ],
)
def test_an_unusable_model_fails_in_one_line_before_anything_is_written_or_sent(
    tmp_path, monkeypatch, model_args, named
):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    refused = f"http://127.0.0.1:{free_port()}/v1"  # nothing listens there
    model_args = tuple(refused if arg == "REFUSED" else arg for arg in model_args)
    dataset = build_dataset(tmp_path / "ds")
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *model_args))
    assert_clean_exit(result, 2)
    line = one_line_error(result)
    assert named in line, line
    if refused in model_args:
        assert refused in line
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


def test_overwrite_with_an_unusable_model_keeps_the_run_already_there(tmp_path, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    dataset = build_dataset(tmp_path / "ds")
    args = eval_args(dataset, tmp_path / "run", tmp_path / "cache", "--episodes", "tiny0-e0")
    assert_clean_exit(run_cli(*args), 0)
    before = manifest(tmp_path / "run")
    result = run_cli(*args, "--overwrite", "--model", "openai/gpt-4o-2024-08-06")
    assert_clean_exit(result, 2)
    assert "$OPENAI_API_KEY" in one_line_error(result)
    assert manifest(tmp_path / "run") == before and (tmp_path / "run" / "summary.json").is_file()


def answers_then_refuses(answered: int):
    """The scripted VLM for the first ``answered`` requests, then HTTP 401 (a revoked key) for every one."""
    count = iter(range(1 << 30))
    return lambda body: scripted_vlm(body) if next(count) < answered else Scripted(status=401)


def test_a_key_refused_mid_run_stops_it_after_three_requests_and_resume_finishes_it(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=scripted_vlm) as server:
        server_args = ("--model", MODEL, "--api-base", server.base_url)
        assert_clean_exit(
            run_cli(*eval_args(dataset, tmp_path / "ref", tmp_path / "ref-cache", *server_args)), 0
        )
        reference_requests = server.request_count
        server.reset(default=answers_then_refuses(2))
        run, cache = tmp_path / "run", tmp_path / "cache"
        stopped = run_cli(*eval_args(dataset, run, cache, *server_args))
        assert_clean_exit(stopped, 2)
        last = stopped.stderr.strip().splitlines()[-1]
        assert last.startswith("error: ") and "refused the API key (HTTP 401)" in last, stopped.stderr
        assert "(3 in a row)" in last and f"--resume {run}" in last
        assert server.request_count == 2 + 3  # two answered; three refused, none retried
        # e0 ended (its two subtasks failed: 401 at verify, then at kss_select) and was written as failed;
        # the third 401 in a row, e1's first request, stopped the run before e1 was written.
        assert manifest(run)["status"] == "stopped"
        assert [path.name for path in episode_files(run)] == ["tiny0-e0.json"]
        assert FAKE_KEY not in stopped.output

        server.reset(default=scripted_vlm)  # the key works again
        resumed = run_cli("eval", str(dataset), "--resume", str(run), "--quiet")
        assert_clean_exit(resumed, 0)
        # --resume replays the failed e0 and e1; the two replies paid for before the stop come from the cache.
        assert server.request_count == reference_requests - 2
        assert results(run, drop=COUNTERS) == results(tmp_path / "ref", drop=COUNTERS)

        server.reset(default=answers_then_refuses(0))
        once = run_cli(
            *eval_args(
                dataset, tmp_path / "once", tmp_path / "cache-once", *server_args, "--stop-after-errors", "1"
            )
        )
        assert_clean_exit(once, 2)
        assert server.request_count == 1 and "(1 in a row)" in once.stderr


def test_resume_checks_the_model_before_touching_the_run(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(default=answers_then_refuses(0)) as server:
        run = tmp_path / "run"
        args = eval_args(dataset, run, tmp_path / "cache", "--model", MODEL, "--api-base", server.base_url)
        assert_clean_exit(run_cli(*args), 2)
    before = manifest(run)  # status stopped; the server is gone now
    resumed = run_cli("eval", str(dataset), "--resume", str(run), "--quiet")
    assert_clean_exit(resumed, 2)
    assert "refused the connection" in one_line_error(resumed)
    assert manifest(run) == before


def test_a_missing_image_fails_before_the_run_naming_the_file(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    (dataset / "scenes" / "tiny0" / "depth" / "000003.png").unlink()
    (dataset / "goals" / "tiny0-e1-0.png").unlink()
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache"))
    assert_clean_exit(result, 2)
    line = one_line_error(result)
    assert "frames.parquet row 3 field 'depth': 'depth/000003.png': image file missing" in line, line
    assert "(and 1 more problems), in 2 episode(s)" in line and "--skip-broken" in line
    assert not (tmp_path / "run").exists()


def truncated_jpeg_frame(dataset: Path, frame_row: int) -> str:
    """Frame ``frame_row``'s colour image re-encoded as a JPEG cut off half-way (a copy interrupted), and
    frames.parquet pointed at it; its path in the scene."""
    scene = dataset / "scenes" / "tiny0"
    table = pq.read_table(scene / "frames.parquet")
    names = table.column("rgb").to_pylist()
    rgb = cv2.imread(str(scene / names[frame_row]))
    names[frame_row] = names[frame_row].replace(".png", ".jpg")
    encoded = cv2.imencode(".jpg", rgb)[1].tobytes()
    (scene / names[frame_row]).write_bytes(encoded[: len(encoded) // 2])
    column = table.schema.get_field_index("rgb")
    pq.write_table(table.set_column(column, table.field(column), pa.array(names, table.field(column).type)),
                   scene / "frames.parquet")  # fmt: skip
    return names[frame_row]


def test_a_truncated_jpeg_fails_before_any_request_naming_the_file(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    broken = truncated_jpeg_frame(dataset, 3)
    with OpenAIServer(default=scripted_vlm) as server:
        args = ("--model", MODEL, "--api-base", server.base_url)
        result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache", *args))
        assert server.request_count == 0
    assert_clean_exit(result, 2)
    line = one_line_error(result)
    assert f"frames.parquet row 3 field 'rgb': '{broken}': truncated JPEG (no end-of-image marker)" in line
    assert "in 2 episode(s): nothing was replayed" in line  # one scene: every episode may see the frame
    assert not (tmp_path / "run").exists()


def test_skip_broken_replays_the_other_episodes_and_reports_the_skipped_apart_from_sr(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    goal = dataset / "goals" / "tiny0-e1-0.png"
    goal.write_bytes(goal.read_bytes()[:-20])  # tiny0-e1's goal image, cut short: no IEND
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache"), "--skip-broken")
    assert_clean_exit(result, 0)
    reason = "'goals/tiny0-e1-0.png': truncated PNG"
    assert "skipped episodes (a broken image; not in SR): tiny0-e1" in result.stderr
    assert re.search(r"^  tiny0-e1: .*episodes\.jsonl.*" + re.escape(reason), result.stderr, re.M)
    run = tmp_path / "run"
    assert {r["episode_id"] for r in results(run)} == {"tiny0-e0"}
    assert summary(run)["overall"]["subtasks"] == 2  # tiny0-e0's two; tiny0-e1's one is in no figure
    assert list(summary(run)["skipped_episodes"]) == ["tiny0-e1"]
    assert reason in summary(run)["skipped_episodes"]["tiny0-e1"]
    assert manifest(run)["episode_ids"] == ["tiny0-e0"]


def corrupt_png_pixels(path: Path) -> None:
    """Replace the compressed pixels (IDAT) of a PNG by bytes zlib cannot inflate, with a correct CRC: the
    file is sound by its structure and fails only when decoded."""
    data = path.read_bytes()
    start = data.index(b"IDAT") - 4
    (length,) = struct.unpack(">I", data[start : start + 4])
    garbage = bytes(range(256)) * (length // 256 + 1)
    chunk = b"IDAT" + garbage[:length]
    path.write_bytes(
        data[: start + 4] + chunk + struct.pack(">I", zlib.crc32(chunk)) + data[start + 12 + length :]
    )


def test_an_image_that_cannot_be_decoded_fails_its_episodes_naming_the_file(tmp_path):
    dataset = build_dataset(tmp_path / "ds")
    corrupt_png_pixels(dataset / "scenes" / "tiny0" / "depth" / "000003.png")  # station 1's view 1
    result = run_cli(*eval_args(dataset, tmp_path / "run", tmp_path / "cache"))
    assert_clean_exit(result, 1)
    # The subtasks that reach station 1 fail there, named: e0's first (it finds the chair at station 0 and
    # walks the final leg, observing the stations nearest its steps, station 1 among them), e0's
    # second (route 1-2) and e1's only one (route 2-1-0); so both episodes fail.
    named = "depth/000003.png field 'depth': missing or unreadable image"
    rows = results(tmp_path / "run")
    errors = {(r["episode_id"], r["subtask_index"]): r["error"] for r in rows if r["error"]}
    assert set(errors) == {("tiny0-e0", 0), ("tiny0-e0", 1), ("tiny0-e1", 0)}, errors
    assert all(named in error for error in errors.values()), errors
    assert "failed episodes: tiny0-e0, tiny0-e1" in result.stderr
    assert re.search(r"^  tiny0-e1: DatasetError: .*" + re.escape(named), result.stderr, re.M), result.stderr
    assert f"--resume {tmp_path / 'run'}" in result.stderr
    assert summary(tmp_path / "run")["failed_episodes"] == ["tiny0-e0", "tiny0-e1"]
    assert summary(tmp_path / "run")["errors"] == 3
    assert manifest(tmp_path / "run")["status"] == "failed"
    assert named in html.unescape((tmp_path / "run" / "report.html").read_text())


def bar_free_lines(stderr: str) -> list[str]:
    """The pieces of a terminal's output between carriage returns and newlines (the bar redraws after \\r)."""
    return [piece.strip() for piece in re.split(r"[\r\n]", stderr) if piece.strip()]


def test_warnings_are_shown_on_their_own_lines_above_the_progress_bar(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    dataset = build_dataset(tmp_path / "ds")
    with OpenAIServer(script=[rate_limited()], default=scripted_vlm) as server:
        args = eval_args(
            dataset, tmp_path / "run", tmp_path / "cache", "--model", MODEL, "--api-base", server.base_url
        )
        args.remove("--quiet")
        result = run_cli(*args, "--set", "vlm.backoff_s=0.01", "--workers", "2")
    assert_clean_exit(result, 0)
    pieces = bar_free_lines(result.stderr)
    # The retry warning, logged in whichever process sent the first request (the episodes start together),
    # reaches this process's stderr as a piece of its own, naming its episode and subtask.
    warnings = [piece for piece in pieces if "RateLimitError" in piece]
    assert len(warnings) == 1, pieces
    where = r"^WARNING \[episode tiny0-e[01] subtask 0\] msgnav_replay\.reasoning: kss_select"
    assert re.match(where, warnings[0]), warnings
    # The bar's phases in order: loading, checking the images (3 stations x 2 frames x 3 images + 1 goal
    # image = 19), subtasks.
    phases = [next(i for i, p in enumerate(pieces) if p.startswith(start)) for start in PHASES]
    assert phases == sorted(phases), pieces
    assert any(piece.startswith("checking images: 100%|") and "19/19" in piece for piece in pieces), pieces
    assert any(piece.startswith("subtasks: 100%") for piece in pieces), pieces


PHASES = ("loading (", "checking images:", "subtasks:")
