"""Protocol profiles and the choices they set that depend on the dataset: the inclusion radius resolved per
dataset, the scene's own vocabulary, and a run's manifest, summary and CLI lines naming the protocol."""

from __future__ import annotations

import dataclasses
import json

import pyarrow.parquet as pq
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.config import MSGNavConfig, load_config
from msgnav_replay.dataset import Dataset
from msgnav_replay.eval import RunFolder
from msgnav_replay.perception import load_perception
from msgnav_replay.replay import graph_builder, resolve_admission


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return Dataset(write_tiny_dataset(tmp_path_factory.mktemp("protocols") / "tiny"))


def test_the_inclusion_radius_is_3_5_m_on_recorded_datasets_and_none_on_procedural_ones(tiny):
    recorded = dataclasses.replace(
        tiny.info, source="ScanNet v2 scans scene0000_00, imported by msgnav-replay"
    )
    procedural = dataclasses.replace(tiny.info, source="msgnav-replay synth, seed 0")
    assert resolve_admission(MSGNavConfig(), recorded).graph.inclusion_radius == 3.5
    assert resolve_admission(MSGNavConfig(), procedural).graph.inclusion_radius is None
    chosen = load_config(overrides=["graph.inclusion_radius=6.0"])
    assert resolve_admission(chosen, recorded).graph.inclusion_radius == 6.0  # a set value is kept
    assert MSGNavConfig().graph.background_categories == ("wall", "floor", "ceiling")


def test_the_scene_vocabulary_is_the_scenes_own_categories(tiny):
    config = load_config(protocol="msgnav-code")
    scene = tiny.scene(tiny.info.scenes[0])
    builder = graph_builder(config, load_perception("gt", config.perception, scene), scene)
    assert builder.graph.vocabulary == ["chair", "table"]  # the tiny scene's two objects, sorted
    default = load_config()
    assert (
        len(graph_builder(default, load_perception("gt", default.perception, scene), scene).graph.vocabulary)
        == 200
    )


def test_an_eval_names_mode_perception_and_protocol_and_gives_both_success_rules(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("MSGNAV_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "run"
    args = ["eval", str(tiny.root), "--model", "local/oracle", "--protocol", "msgnav-code", "--out", str(out)]
    result = CliRunner().invoke(main, [*args, "--quiet", "--set", "perception.min_mask_pixels=1"])
    assert result.exit_code == 0, result.output
    last = result.output.strip().splitlines()[-1]
    described = "route · perception gt (detection upper bound) · protocol msgnav-code · success any-stop"
    assert last == f"what SR is: {described}"
    manifest = json.loads((out / "manifest.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert (manifest["protocol"], manifest["success_rule"]) == ("msgnav-code", "any-stop")
    assert (summary["protocol"], summary["success_rule"]) == ("msgnav-code", "any-stop")
    rows = pq.read_table(out / "results.parquet").to_pylist()
    near = [
        r["distance_to_goal"] is not None and r["distance_to_goal"] < manifest["success_distance"]
        for r in rows
    ]
    assert summary["overall"]["sr_any_stop"] == pytest.approx(sum(near) / len(rows))
    assert summary["overall"]["sr"] == summary["overall"]["sr_any_stop"]  # the profile's rule
    stops = [r["stopped"] and n for r, n in zip(rows, near, strict=True)]
    assert summary["overall"]["sr_stop"] == pytest.approx(sum(stops) / len(rows))
    decisions = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert decisions and not [
        d for d in decisions if "of at most" in d["text"]
    ]  # route mode: no route length
    report = (out / "report.html").read_text()
    assert "protocol msgnav-code" in report


def test_msgnav_code_verifies_on_the_views_of_the_last_stations_before_the_leg(tiny, tmp_path, monkeypatch):
    # The public code verifies on the last 5 steps' views (verify_views = "recent", verify_steps = 5): each
    # verify call's views are the current views of the stations the subtask stood at up to the call, oldest
    # first, as that subtask's find_target calls showed them there (the same frames give the same JPEGs).
    monkeypatch.setenv("MSGNAV_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "run"
    args = ["eval", str(tiny.root), "--model", "local/oracle", "--protocol", "msgnav-code", "--out", str(out)]
    small = ["--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2"]
    result = CliRunner().invoke(main, [*args, "--quiet", *small, "--set", "graph.min_points=2"])
    assert result.exit_code == 0, result.output
    folder = RunFolder(out)
    decisions = [json.loads(folder.with_context(d).model_dump_json()) for d in folder.decisions()]

    def views(call: dict) -> list[str]:
        return [call["image_hashes"][view["index"] - 1] for view in call["variables"]["views"]]

    verified = 0
    for call in (d for d in decisions if d["template"] == "verify"):
        before = [
            d
            for d in decisions
            if d["template"] == "find_target"
            and (d["episode_id"], d["subtask_index"]) == (call["episode_id"], call["subtask_index"])
            and d["step"] <= call["step"]
        ]
        stations = list(dict.fromkeys(d["station_id"] for d in before))[-5:]
        shown = {d["station_id"]: views(d) for d in before}
        assert views(call) == [h for station in stations for h in shown[station]]
        verified += 1
    # tiny0-e1 verifies at its second station (route 2-1-0): the views of stations 2 and 1, 2 each
    e1 = next(d for d in decisions if d["template"] == "verify" and d["episode_id"] == "tiny0-e1")
    assert (e1["station_id"], len(views(e1))) == (1, 4) and verified == 3
