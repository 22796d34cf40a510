"""Perception plugins installed from outside the package: a test distribution (its module and a
``*.dist-info`` with METADATA and entry_points.txt, as pip leaves them) in a folder put on the path is
found, configured with ``--set``, checked, recorded in the manifest, replaces the built-in it names, and
clashes with a second third party of the same name."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.config import ConfigError, load_config
from msgnav_replay.entry_points import PERCEPTION_GROUP, PluginError, find_plugin
from msgnav_replay.perception import available_perception

PLUGIN_MODULE = Path(__file__).parent / "plugin_distribution" / "acme_perception.py"
PLUGIN_CLASS = "acme_perception:OneCategoryPerception"
SMALL_OBJECTS = ("perception.min_mask_pixels=4", "graph.dbscan_min_points=2", "graph.min_points=2")
"""The tiny dataset draws objects as 5x5 patches."""
VENV_BIN = Path(sys.executable).parent


def write_distribution(site: Path, name: str, version: str, entry_points: dict[str, str]) -> Path:
    """Install the plugin module into ``site`` as distribution ``name`` registering ``entry_points``
    ({plugin name: module:Class}) in the perception group."""
    site.mkdir(parents=True, exist_ok=True)
    shutil.copy(PLUGIN_MODULE, site / PLUGIN_MODULE.name)
    info = site / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    registered = "".join(f"{plugin} = {target}\n" for plugin, target in entry_points.items())
    (info / "entry_points.txt").write_text(f"[{PERCEPTION_GROUP}]\n{registered}")
    return site


def run_eval(dataset: Path, run: Path, *overrides: str):
    settings = [arg for override in (*SMALL_OBJECTS, *overrides) for arg in ("--set", override)]
    arguments = ["eval", str(dataset), "--out", str(run), "--model", "local/oracle", "--cache", "off"]
    return CliRunner().invoke(main, [*arguments, "--quiet", *settings])


def prompted_categories(run: Path) -> set[str]:
    """Categories of the graph objects listed in the run's prompts ("0: chair [room] -> ..." in kss_select,
    "Object 0: chair [room]" in find_target)."""
    lines = (run / "decisions.jsonl").read_text().splitlines()
    prompts = [json.loads(line)["text"] for line in lines]
    return {name for text in prompts for name in re.findall(r"^(?:Object )?\d+: (\w+)", text, re.M)}


def test_builtins_are_entry_points_of_this_distribution():
    source = find_plugin(PERCEPTION_GROUP, "gt")
    assert (source.distribution, source.target) == (
        "msgnav-replay",
        "msgnav_plugins.perception.gt:GroundTruthPerception",
    )
    assert available_perception() == ["gt", "yolo-world"]


def test_a_plugin_from_outside_is_found_configured_and_recorded(tmp_path, monkeypatch):
    site = write_distribution(tmp_path / "site", "acme-perception", "1.2.3", {"one-category": PLUGIN_CLASS})
    monkeypatch.syspath_prepend(str(site))
    assert available_perception() == ["gt", "one-category", "yolo-world"]
    dataset = write_tiny_dataset(tmp_path / "ds")

    result = run_eval(
        dataset, tmp_path / "run", "perception.plugin=one-category", "perception.category=table"
    )
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["config"]["perception"] == {
        "plugin": "one-category",
        "min_mask_pixels": 4,
        "seed": 0,
        "rooms": "ground-truth",  # the oracle's default
        "room_types": ["bathroom", "bedroom", "dining room", "hallway", "kitchen", "living room", "office"],
        "room_margin": 0.01,
        "category": "table",
        "confidence": 0.5,
    }
    assert manifest["perception_plugin"] == {
        "group": PERCEPTION_GROUP,
        "name": "one-category",
        "target": PLUGIN_CLASS,
        "distribution": "acme-perception",
        "version": "1.2.3",
    }
    # The tiny scene holds a chair and a table: the plugin, told to, detected only the table.
    assert prompted_categories(tmp_path / "run") == {"table"}


def test_a_bad_plugin_option_exits_2_with_one_line_in_a_fresh_process(tmp_path):
    site = write_distribution(tmp_path / "site", "acme-perception", "1.2.3", {"one-category": PLUGIN_CLASS})
    dataset = write_tiny_dataset(tmp_path / "ds")
    environment = {**os.environ, "PYTHONPATH": str(site)}
    cases = {
        "perception.confidence=high": "error: --set perception.confidence=high: 'perception.confidence' "
        "expects a valid number, got str ('high')",
        "perception.miss_rate=0.2": "error: --set perception.miss_rate=0.2: unknown config key "
        "'perception.miss_rate' (valid keys of [perception] with plugin 'one-category': plugin, "
        "min_mask_pixels, seed, rooms, room_types, room_margin, category, confidence)",
    }
    for override, message in cases.items():
        command = [VENV_BIN / "msgnav-replay", "eval", dataset, "--out", tmp_path / "run"]
        command += ["--set", "perception.plugin=one-category", "--set", override]
        done = subprocess.run(command, capture_output=True, text=True, env=environment, timeout=300)
        assert (done.returncode, done.stderr.strip()) == (2, message)
    assert not (tmp_path / "run").exists()


def test_a_third_party_gt_replaces_the_builtin(tmp_path, monkeypatch):
    site = write_distribution(tmp_path / "site", "acme-gt", "0.3", {"gt": PLUGIN_CLASS})
    monkeypatch.syspath_prepend(str(site))
    assert find_plugin(PERCEPTION_GROUP, "gt").distribution == "acme-gt"
    with pytest.raises(
        ConfigError,
        match="valid keys of \\[perception\\] with plugin 'gt': plugin, min_mask_pixels, "
        "seed, rooms, room_types, room_margin, category, confidence\\)",
    ):
        load_config(None, ["perception.miss_rate=0.2"])  # the built-in's option is gone with it
    dataset = write_tiny_dataset(tmp_path / "ds")

    result = run_eval(dataset, tmp_path / "run")  # no perception.plugin: the default, gt
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["config"]["perception"]["category"] == "chair"
    assert (manifest["perception_plugin"]["distribution"], manifest["perception_plugin"]["version"]) == (
        "acme-gt",
        "0.3",
    )
    assert prompted_categories(tmp_path / "run") == {"chair"}


def test_two_third_parties_registering_one_name_are_an_error_naming_both(tmp_path, monkeypatch):
    site = write_distribution(tmp_path / "site", "acme-gt", "0.3", {"gt": PLUGIN_CLASS})
    write_distribution(site, "other-gt", "2.0", {"gt": "acme_perception:OneCategoryPerception"})
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(PluginError) as raised:
        find_plugin(PERCEPTION_GROUP, "gt")
    assert str(raised.value) == (
        f"plugin 'gt' of group {PERCEPTION_GROUP} is registered by acme-gt 0.3 ({PLUGIN_CLASS}) and "
        f"other-gt 2.0 ({PLUGIN_CLASS}): uninstall all but one"
    )
    with pytest.raises(
        ConfigError, match="config: 'perception.plugin': plugin 'gt' .* acme-gt 0.3 .* other-gt 2.0"
    ):
        load_config()
