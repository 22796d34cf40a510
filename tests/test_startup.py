"""What a command imports: ``--help``, a command's mistakes and a missing dataset answer without litellm,
torch, open3d or Ray, and an eval with an embedded provider answered from the reply cache never imports
litellm or its HTTP stack (checked in fresh processes, by ``sys.modules``)."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import COMMANDS, main

HEAVY = ("litellm", "openai", "httpx", "torch", "open3d", "ray")

IMPORTED_AFTER = f"""
HEAVY = {HEAVY!r}
import json, sys
from msgnav_replay.cli import main
try:
    main(sys.argv[1:], prog_name="msgnav-replay")
except SystemExit as exit_request:
    code = exit_request.code
print(json.dumps({{"code": code, "heavy": sorted(m for m in HEAVY if m in sys.modules)}}))
"""


def imported_by(*args: str) -> dict:
    """Exit code and the heavy modules loaded by ``msgnav-replay ARGS`` run in a fresh interpreter."""
    done = subprocess.run(
        [sys.executable, "-c", IMPORTED_AFTER, *args], capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.splitlines()[-1])


@pytest.mark.parametrize(
    ("args", "code"),
    [
        (("--help",), 0),
        (("eval", "--help"), 0),
        (("eval", "/nonexistent/dataset"), 2),
        (("eval", "/nonexistent/dataset", "--set", "vvd.nope=1"), 2),
        (("cache", "--help"), 0),
    ],
)
def test_help_and_mistakes_import_no_model_library(args, code):
    assert imported_by(*args) == {"code": code, "heavy": []}


def test_the_command_listing_shows_each_commands_own_first_sentence():
    for name, (module, attribute, first_sentence) in COMMANDS.items():
        command = getattr(importlib.import_module(module, "msgnav_replay.cli"), attribute)
        assert command.name == name
        assert command.get_short_help_str(limit=1000) == first_sentence, name
    listing = CliRunner().invoke(main, ["--help"]).output
    assert "eval      Replay DATASET and run MSGNav on it." in listing


def test_a_cached_embedded_provider_run_imports_no_litellm(tmp_path: Path):
    dataset = write_tiny_dataset(tmp_path / "ds")
    cache = tmp_path / "cache"
    common = ("eval", str(dataset), "--model", "local/oracle", "--cache-dir", str(cache), "--quiet")
    small = ("--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2")
    first = CliRunner().invoke(main, [*common, *small, "--out", str(tmp_path / "first")])
    assert first.exit_code == 0, first.output
    cached = imported_by(*common, *small, "--out", str(tmp_path / "cached"))
    assert cached == {"code": 0, "heavy": []}
    summary = json.loads((tmp_path / "cached" / "summary.json").read_text())
    assert summary["vlm"]["requests"] == 0 and summary["vlm"]["cache_hits"] == summary["vlm"]["calls"] > 0
