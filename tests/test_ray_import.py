"""``datasets import goat-hm3d --executor ray``: the scenes converted as tasks on a local Ray cluster (2 CPUs
on this machine) are the files a local import writes, a second run keeps them, a scene's error comes back
as one line naming its file, and without Ray the option says so in one line."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest
from _hm3d_inputs import goat_content
from _import_checks import assert_fails_cleanly
from test_import_goat import HASH, import_goat, scene_folder, write_inputs
from test_resumable_build import dataset_files


@pytest.fixture(scope="module")
def local_cluster():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    return write_inputs(tmp_path_factory.mktemp("goat_ray"), upper_floor=False, content=goat_content())


@pytest.mark.slow  # starts a Ray cluster: CI runs it after the suite
def test_scenes_converted_on_a_ray_cluster_are_the_files_of_a_local_import(local_cluster, inputs, tmp_path):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert import_goat(inputs, local, "--size", "48x36").exit_code == 0
    result = import_goat(inputs, on_ray, "--size", "48x36", "--executor", "ray", "--workers", "2")
    assert result.exit_code == 0, result.output
    assert dataset_files(on_ray) == dataset_files(local)
    assert "peak memory of its worker" in result.output  # measured in the task's own worker process
    again = import_goat(inputs, on_ray, "--size", "48x36", "--executor", "ray")
    assert again.exit_code == 0 and "kept: converted before" in again.output, again.output
    # A scene whose mesh breaks on the cluster fails the import as it does locally: one line naming it.
    broken = Path(shutil.copytree(inputs, tmp_path / "broken"))
    glb = scene_folder(broken) / f"{HASH}.glb"
    glb.write_bytes(glb.read_bytes()[:-200])
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(broken, out, "--executor", "ray"), out, f"{HASH}.glb")


def test_executor_ray_without_ray_says_so_in_one_line(inputs, tmp_path, monkeypatch):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real_find_spec(name, *a)
    )
    out = tmp_path / "out"
    assert_fails_cleanly(import_goat(inputs, out, "--executor", "ray"), out, "pip install -e '.[ray]'")
