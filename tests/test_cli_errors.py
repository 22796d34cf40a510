"""Mistakes on the ``eval`` command line are answered before the replay's heavy imports: a missing dataset
folder and an unknown ``--set`` key exit 2 with one line, in a fresh process that never imported torch,
litellm or open3d (``benchmarks/cli_errors.py`` times them)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
from _tiny_dataset import write_tiny_dataset

from msgnav_replay.config import VVDConfig

HEAVY_MODULES = ("torch", "litellm", "open3d")
RUN_CLI_AND_LIST_HEAVY_IMPORTS = """
import sys
from msgnav_replay.cli import main
try:
    main(sys.argv[1:])
finally:
    print(*sorted(m for m in {heavy!r} if m in sys.modules), file=sys.stdout)
"""


def run_fresh(*args: str) -> subprocess.CompletedProcess:
    """``msgnav-replay ARGS`` in a new interpreter; its stdout ends with the heavy modules it imported."""
    script = RUN_CLI_AND_LIST_HEAVY_IMPORTS.format(heavy=HEAVY_MODULES)
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("mistake", ["missing dataset", "unknown key", "negative length", "zero length"])
def test_a_command_line_mistake_exits_2_with_one_line_before_the_heavy_imports(tmp_path, mistake):
    dataset = write_tiny_dataset(tmp_path / "ds")
    if mistake == "missing dataset":
        missing = tmp_path / "nonexistent"
        done = run_fresh("eval", str(missing), "--out", str(tmp_path / "run"))
        expected = f"error: {missing}: dataset folder not found"
    elif mistake.endswith("length"):
        value = "-1" if mistake == "negative length" else "0"
        setting = f"navigation.walk_step_length={value}"
        done = run_fresh("eval", str(dataset), "--out", str(tmp_path / "run"), "--set", setting)
        expected = (
            f"error: --set {setting}: 'navigation.walk_step_length' = {value} is out of range: "
            "expected a value > 0"
        )
    else:
        done = run_fresh("eval", str(dataset), "--out", str(tmp_path / "run"), "--set", "vvd.nope=1")
        keys = ", ".join(f.name for f in dataclasses.fields(VVDConfig))
        expected = f"error: --set vvd.nope=1: unknown config key 'vvd.nope' (valid keys of [vvd]: {keys})"
    assert (done.returncode, done.stderr.strip()) == (2, expected)
    assert done.stdout.strip() == "", f"imported {done.stdout.strip()} before answering"
    assert not (tmp_path / "run").exists()
