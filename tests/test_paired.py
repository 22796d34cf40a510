"""Paired statistics with hand-worked values (McNemar p, the episode bootstrap's interval, verdicts), and
compare's protocol check, several runs and JSON keys on hand-made runs."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from eval_fakes import make_result, make_run

from msgnav_replay.cli import main
from msgnav_replay.eval import (
    RunFolder,
    check_protocol,
    compare_runs,
    episode_bootstrap_ci,
    format_runs,
    mcnemar_p,
    paired_statistics,
    verdict,
)


def test_mcnemar_p_by_hand():
    # b=1, c=6: 2 * P(X <= 1), X ~ Bin(7, 1/2) = 2 * (1 + 7) / 128 = 0.125
    assert mcnemar_p(1, 6) == pytest.approx(0.125, abs=1e-15)
    assert mcnemar_p(6, 1) == mcnemar_p(1, 6)
    # b=0, c=5: 2 * (1/32) = 0.0625
    assert mcnemar_p(0, 5) == pytest.approx(0.0625, abs=1e-15)
    # b=3, c=3: 2 * P(X <= 3), X ~ Bin(6, 1/2) = 2 * 42/64 > 1 -> 1
    assert mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(0, 0) == 1.0


def test_bootstrap_of_a_constant_difference_is_that_difference():
    episodes = ["e0", "e0", "e1", "e2"]
    assert episode_bootstrap_ci(episodes, [0.5] * 4) == (0.5, 0.5)


def test_bootstrap_resamples_whole_episodes():
    # e0 holds 3 subtasks with difference 1, e1 one with 0. Two episodes drawn with replacement:
    # (e0, e0) -> 3/3 = 1 (p 1/4), (e1, e1) -> 0/1 = 0 (p 1/4), mixed -> (3 + 0)/(3 + 1) = 3/4 (p 1/2).
    # 25 % of the means are 0 and 25 % are 1, so the 2.5th and 97.5th percentiles are exactly 0 and 1.
    assert episode_bootstrap_ci(["e0", "e0", "e0", "e1"], [1.0, 1.0, 1.0, 0.0]) == (0.0, 1.0)
    # The same differences as four independent episodes give a narrower interval: no mean is 0 or 1
    # unless all four draws agree (p 1/256 + 81/256 for 1; 1/256 for 0), so the 2.5th percentile is above 0.
    low, high = episode_bootstrap_ci(["a", "b", "c", "d"], [1.0, 1.0, 1.0, 0.0])
    assert 0.0 < low <= 0.5 and high == 1.0


def test_bootstrap_is_seeded_and_bounded_by_the_episode_means():
    episodes = [f"e{i // 3}" for i in range(30)]
    differences = [float((i * 7) % 3 - 1) for i in range(30)]
    first = episode_bootstrap_ci(episodes, differences, seed=3)
    assert first == episode_bootstrap_ci(episodes, differences, seed=3)
    means = [sum(differences[i : i + 3]) / 3 for i in range(0, 30, 3)]
    assert min(means) <= first[0] <= first[1] <= max(means)


def test_verdicts_follow_the_interval():
    assert verdict((0.01, 0.2)) == "better"
    assert verdict((-0.2, -0.01)) == "worse"
    assert verdict((0.0, 0.2)) == verdict((-0.1, 0.1)) == "not distinguishable at 95 %"
    # a success rate needs McNemar's agreement too: one flip alone gives the interval [1, 1] but p = 1
    assert verdict((1.0, 1.0), mcnemar_p(0, 1)) == "not distinguishable at 95 %"
    assert verdict((0.1, 0.3), mcnemar_p(0, 6)) == "better"  # p = 2/64


def flips_runs():
    """Four episodes of two object subtasks: A succeeds in 3, B in 6 (b = 1 A only, c = 4 B only)."""
    hit, miss = 0.1, 0.9  # metres to the goal, against the 0.25 m success distance
    a = [(hit, hit), (miss, miss), (hit, miss), (miss, miss)]
    b = [(hit, miss), (hit, hit), (hit, hit), (miss, hit)]
    build = lambda distances: {  # noqa: E731
        f"e{e}": [make_result(f"e{e}", i, "object", d, 1.0, 1.0) for i, d in enumerate(pair)]
        for e, pair in enumerate(distances)
    }
    return build(a), build(b)


def test_paired_statistics_over_matched_subtasks():
    a, b = flips_runs()
    paired = paired_statistics([r for e in a.values() for r in e], [r for e in b.values() for r in e])
    sr = paired.metric("sr")
    # A: 3/8, B: 6/8 -> delta 3/8; flips: e0#1 A only (b = 1), e1#0, e1#1, e2#1, e3#1 B only (c = 4)
    assert (sr.a, sr.b, sr.delta) == (3 / 8, 6 / 8, 3 / 8)
    assert sr.flips == (1, 4) and sr.p_mcnemar == pytest.approx(2 * (1 + 5) / 32)
    # per-episode sums of b - a: e0 -1, e1 +2, e2 +1, e3 +1 (two subtasks each): every mean in [-1/2, 1]
    assert -0.5 <= sr.ci95[0] <= sr.delta <= sr.ci95[1] <= 1.0
    assert (paired.n_subtasks, paired.n_episodes) == (8, 4)
    # SPL = S * 1 / max(1, 1) = S here, so its figures are SR's
    assert paired.metric("spl").delta == sr.delta and paired.metric("spl").p_mcnemar is None
    assert paired.metric("by_goal_type.object.sr").delta == sr.delta
    assert paired.metric("by_goal_type.image.sr") is None  # no image goal matched
    # at 1.0 m every stop succeeds in both runs: nothing flips
    assert (
        paired.metric("sr_at_threshold.1.0").delta == 0
        and paired.metric("sr_at_threshold.1.0").p_mcnemar == 1
    )


def write_pair(tmp_path, manifest_b: dict | None = None):
    a_episodes, b_episodes = flips_runs()
    a, b = make_run(tmp_path / "a", episodes=a_episodes), make_run(tmp_path / "b", episodes=b_episodes)
    common = {"dataset_hash": "1" * 64, "mode": "route", "config": {"vvd": {"enabled": True}}}
    a.update_manifest(common)
    b.update_manifest({**common, **(manifest_b or {})})
    return a, b


def test_compare_json_carries_the_paired_keys_and_what_varies(tmp_path):
    a, b = write_pair(tmp_path, {"config": {"vvd": {"enabled": False}}, "model": "local/oracle"})
    result = CliRunner().invoke(main, ["compare", str(a.path), str(b.path), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    paired = payload["paired"]
    assert paired["sr"]["delta"] == 3 / 8 and paired["sr"]["p_mcnemar"] == pytest.approx(6 / 16)
    assert len(paired["sr"]["ci95"]) == 2 and paired["sr"]["verdict"] in (
        "better",
        "not distinguishable at 95 %",
    )
    assert paired["spl"]["delta"] == 3 / 8 and paired["sr_at_threshold"]["0.25"]["delta"] == 3 / 8
    assert (paired["n_subtasks"], paired["n_episodes"]) == (8, 4)
    assert payload["varies"] == ["config.vvd.enabled: true -> false", "model: local/semantic -> local/oracle"]
    text = CliRunner().invoke(main, ["compare", str(a.path), str(b.path)]).output
    assert "what this comparison varies:\n  config.vvd.enabled: true -> false\n" in text
    assert "p = 0.375 (flips 1 A only, 4 B only)" in text


def test_runs_on_other_data_are_refused_in_one_line_unless_allowed(tmp_path):
    a, b = write_pair(tmp_path, {"dataset_hash": "2" * 64})
    result = CliRunner().invoke(main, ["compare", str(a.path), str(b.path), "--json"])
    assert result.exit_code == 2
    assert (
        result.output.strip().count("\n") == 0
        and "dataset hash 111111111111 != 222222222222" in result.output
    )
    allowed = CliRunner().invoke(main, ["compare", str(a.path), str(b.path), "--allow-mismatch", "--json"])
    assert allowed.exit_code == 0, allowed.output
    assert json.loads(allowed.output)["paired"]["n_subtasks"] == 8


def test_an_old_manifest_is_compared_with_a_note(tmp_path):
    a, b = write_pair(tmp_path)
    manifest = RunFolder(b.path).read_manifest()
    del manifest["mode"], manifest["config"]
    RunFolder(b.path).write_manifest(manifest)
    check = check_protocol(RunFolder(a.path).read_manifest(), manifest)
    assert check.mismatch is None
    assert "run B records no mode (an older manifest): not checked" in check.notes
    comparison = compare_runs(a.path, b.path)
    assert "run B records no config (an older manifest): not checked" in comparison.notes


def test_three_runs_one_column_per_run_against_the_first(tmp_path):
    a, b = write_pair(tmp_path, {"config": {"vvd": {"enabled": False}}})
    result = CliRunner().invoke(main, ["compare", str(a.path), str(b.path), str(a.path), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    assert payload["base"] == str(a.path) and [r["run_b"] for r in payload["runs"]] == [
        str(b.path),
        str(a.path),
    ]
    assert payload["paired"] == payload["runs"][0]["paired"]  # the top level is R1 against BASE
    assert payload["runs"][1]["paired"]["sr"]["delta"] == 0 and payload["runs"][1]["varies"] == []
    text = format_runs([compare_runs(a.path, b.path), compare_runs(a.path, a.path)])
    header = next(line for line in text.splitlines() if line.startswith("metric"))
    assert "R1" in header and "R2" in header
    assert "  R2: nothing the manifests record" in text
    html = CliRunner().invoke(
        main, ["compare", str(a.path), str(b.path), str(a.path), "--html", str(tmp_path / "c.html")]
    )
    assert html.exit_code == 0 and (tmp_path / "c.html").read_text().count('<h2 class="change">R') == 2
