"""Reply cassettes: ``cache export`` writes the replies one run used as sorted JSON lines; ``eval
--cache-file`` replays the run from it alone (read-only, a fresh cache folder, no request, the file
untouched), and a call it lacks stops the run with exit 4, naming where and showing the nearest recorded
prompt as a diff. Also the CI test the README gives users, run as they would run it."""

from __future__ import annotations

import gzip
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_eval_e2e import COUNTERS, assert_clean_exit, build_dataset, eval_args, results, run_cli, summary

from msgnav_replay.vlm import CachedReply, Cassette, CassetteEntry, CassetteError, write_cassette

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path, Path]:
    """A local/semantic run of the tiny dataset (success within 1 m) and its cassette: (dataset, run,
    cassette)."""
    root = tmp_path_factory.mktemp("cassette")
    dataset = build_dataset(root / "ds", success_distance=1.0)
    assert_clean_exit(run_cli(*eval_args(dataset, root / "run", root / "cache")), 0)
    cassette = root / "replies.jsonl"
    exported = run_cli(
        "cache", "export", "--cache-dir", str(root / "cache"), str(root / "run"), str(cassette)
    )
    assert_clean_exit(exported, 0)
    return dataset, root / "run", cassette


def replay_args(dataset: Path, out: Path, cassette: Path, *extra: str) -> list[str]:
    cache = out.parent / f"{out.name}-cache"
    return eval_args(dataset, out, cache, "--cache", "read-only", "--cache-file", str(cassette), *extra)


def test_export_writes_each_used_reply_once_sorted_in_call_order(recorded):
    _, run, cassette = recorded
    decisions = [json.loads(line) for line in (run / "decisions.jsonl").read_text().splitlines()]
    used = {key for decision in decisions for key in decision["cache_keys"]}
    lines = cassette.read_text().splitlines()
    entries = [json.loads(line) for line in lines]
    assert len(lines) == len(used) and {e["key"] for e in entries} == used
    order = [(e["episode_id"], e["subtask_index"], e["step"], e["template"], e["repair"]) for e in entries]
    assert order == sorted(order)
    assert all(list(e) == sorted(e) and "created" not in e["reply"] for e in entries)
    first = next(d for d in decisions if d["cache_keys"])
    entry = next(e for e in entries if e["key"] == first["cache_keys"][0])
    assert entry["prompt"] == first["text"] and entry["reply"]["text"] == first["raw_reply"].split("\n[")[0]


def test_export_again_and_gzipped_give_the_same_text(recorded, tmp_path):
    _, run, cassette = recorded
    cache = cassette.parent / "cache"
    for name in ("again.jsonl", "again.jsonl.gz", "twice.jsonl.gz"):
        assert_clean_exit(
            run_cli("cache", "export", "--cache-dir", str(cache), str(run), str(tmp_path / name)), 0
        )
    assert (tmp_path / "again.jsonl").read_bytes() == cassette.read_bytes()
    assert gzip.decompress((tmp_path / "again.jsonl.gz").read_bytes()) == cassette.read_bytes()
    assert (tmp_path / "again.jsonl.gz").read_bytes() == (tmp_path / "twice.jsonl.gz").read_bytes()


def test_a_cassette_replays_the_run_in_a_fresh_cache_folder_without_a_request(recorded, tmp_path):
    dataset, run, cassette = recorded
    before, modified = cassette.read_bytes(), cassette.stat().st_mtime_ns
    replayed = tmp_path / "replay"
    assert_clean_exit(run_cli(*replay_args(dataset, replayed, cassette)), 0)
    assert results(replayed, COUNTERS) == results(run, COUNTERS)
    assert summary(replayed)["vlm"]["requests"] == 0
    assert summary(replayed)["vlm"]["cache_hits"] == summary(run)["vlm"]["calls"]
    assert cassette.read_bytes() == before and cassette.stat().st_mtime_ns == modified
    # the cassette answered every call: the reply cache was never opened (only the replay cache of per-frame
    # work, in its own subfolder, was written)
    assert sorted(p.name for p in (tmp_path / "replay-cache").iterdir()) == ["replay"]


def test_a_changed_template_stops_with_exit_4_naming_the_call_and_showing_the_diff(recorded, tmp_path):
    dataset, _, cassette = recorded
    prompts = tmp_path / "prompts"
    prompts.mkdir()
    template = (REPO / "prompts" / "find_target.j2").read_text()
    assert template.count('"%.2f, %.2f, %.2f"') == 1
    (prompts / "find_target.j2").write_text(template.replace('"%.2f, %.2f, %.2f"', '"%.1f, %.1f, %.1f"'))
    missed = run_cli(*replay_args(dataset, tmp_path / "run", cassette, "--prompts", str(prompts)))
    assert_clean_exit(missed, 4)
    assert "no reply for template 'find_target'" in missed.output
    assert "at episode tiny0-e0, station 0" in missed.output  # e0's first station, its first find_target
    removed = [line for line in missed.output.splitlines() if line.startswith("-Object ")]
    added = [line for line in missed.output.splitlines() if line.startswith("+Object ")]
    # the one object line of that prompt (the chair, detected near (0.5, 0.45, 1.25)), its position now
    # at one decimal instead of two; nothing else changed
    number = r"-?\d+\.\d"
    assert len(removed) == len(added) == 1, missed.output
    assert re.fullmatch(rf"-Object 0: chair at \(({number}\d, ){{2}}{number}\d\) \[.*\]", removed[0])
    assert re.fullmatch(rf"\+Object 0: chair at \(({number}, ){{2}}{number}\) \[.*\]", added[0])
    changed = [line for line in missed.output.splitlines() if line[:1] in "+-" and line[:3] not in "+++---"]
    assert changed == removed + added


def test_an_unreadable_cassette_is_bad_input_naming_file_and_line(recorded, tmp_path):
    dataset, _, cassette = recorded
    broken = tmp_path / "broken.jsonl"
    broken.write_text(cassette.read_text().splitlines()[0] + "\n{not json\n")
    with pytest.raises(CassetteError, match=r"broken\.jsonl, line 2: not a cassette line"):
        Cassette(broken)
    failed = run_cli(*replay_args(dataset, tmp_path / "run", broken))
    assert_clean_exit(failed, 2)
    assert "broken.jsonl, line 2" in failed.output and not (tmp_path / "run").exists()
    off = run_cli(
        *eval_args(dataset, tmp_path / "off", tmp_path / "c", "--cache", "off", "--cache-file", str(cassette))
    )
    assert_clean_exit(off, 2)
    assert "--cache-file" in off.output


def test_nearest_prompt_is_the_most_alike_of_the_template(tmp_path):
    reply = CachedReply("Object 1", "stop", 1, 1, 0.0, "find_target", "m", 0.0)
    recorded = (
        ("k1", 0, "find_target", "Target: a chair.\nObject 1: chair"),
        ("k2", 1, "find_target", "Target: a table.\nObject 2: table"),
        ("k3", 2, "verify", "Target: a chair.\nObject 1: chair at (1, 2)"),
    )
    entries = [
        CassetteEntry(
            key=key,
            episode_id="e",
            subtask_index=0,
            step=step,
            station_id=step,
            template=template,
            repair=0,
            prompt=prompt,
            reply=reply,
        )
        for key, step, template, prompt in recorded
    ]
    write_cassette(tmp_path / "c.jsonl", entries)
    cassette = Cassette(tmp_path / "c.jsonl")
    # k1 shares both lines but one's end; k2 only "Target: a " and "Object "; k3 is another template's
    nearest = cassette.nearest("find_target", "Target: a chair.\nObject 1: chair at (1, 2)")
    assert nearest is not None and nearest.entry.key == "k1"
    assert nearest.diff.splitlines()[-2:] == ["-Object 1: chair", "+Object 1: chair at (1, 2)"]
    assert cassette.get("k2") == reply and cassette.get("k4") is None
    assert cassette.nearest("explore_frontier", "x") is None


# ----------------------------------------------------------------------- the README's test, as users run it
README_TEST_START = "def test_navigation_replays_offline"


def test_the_readme_ci_test_passes_against_a_cassette(recorded, tmp_path):
    """The README's test, copied from it and run with pytest in a folder laid out as it says."""
    dataset, run, cassette = recorded
    readme = (REPO / "README.md").read_text()
    start = readme.index("```python\n", readme.index("### Replies as a CI fixture")) + len("```python\n")
    code = readme[start : readme.index("```", start)]
    assert README_TEST_START in code
    user = tmp_path / "user-repo"
    (user / "tests" / "data").mkdir(parents=True)
    (user / "tests" / "test_navigation.py").write_text(code)
    (user / "tests" / "data" / "replies.jsonl").write_bytes(cassette.read_bytes())
    (user / "tests" / "data" / "msgnav.toml").write_text(
        "[perception]\nmin_mask_pixels = 4\n[graph]\ndbscan_min_points = 2\nmin_points = 2\n"
    )
    shutil.copytree(dataset, user / "tests" / "data" / "tiny")
    env = {"PATH": f"{VENV_BIN}:/usr/bin:/bin", "HOME": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
        cwd=user,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 passed" in done.stdout
    assert summary(run)["overall"]["sr"] >= 0.5  # what the README test asserts held for the recorded run
