"""What a command imports: ``--help``, a command's mistakes and a missing dataset answer without litellm,
torch, open3d or Ray, and an eval with an embedded provider never imports litellm or its HTTP stack, cold
or cached (checked in fresh processes, by ``sys.modules``): its token counts are litellm's, worked out
without it."""

from __future__ import annotations

import base64
import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import COMMANDS, main

HEAVY = ("litellm", "openai", "httpx", "torch", "open3d", "ray")

IMPORTED_AFTER = """
import json, sys
WATCHED = json.loads(sys.argv.pop(1))
from msgnav_replay.cli import main
try:
    main(sys.argv[1:], prog_name="msgnav-replay")
except SystemExit as exit_request:
    code = exit_request.code
print(json.dumps({"code": code, "heavy": sorted(m for m in WATCHED if m in sys.modules)}))
"""


def imported_by(*args: str, watched: tuple[str, ...] = HEAVY) -> dict:
    """Exit code and the ``watched`` modules loaded by ``msgnav-replay ARGS`` run in a fresh interpreter."""
    done = subprocess.run(
        [sys.executable, "-c", IMPORTED_AFTER, json.dumps(watched), *args],
        capture_output=True,
        text=True,
        check=True,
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


@pytest.mark.parametrize(
    "args",
    [
        ("eval", "/nonexistent/dataset"),
        ("compare", "/nonexistent/a", "/nonexistent/b"),
        ("report", "/nonexistent/run"),
        ("score", "/nonexistent/run"),
        ("graph", "/nonexistent/dataset"),
        ("prompts", "bench", "/nonexistent/run", "--template", "verify"),
    ],
)
def test_a_missing_input_answers_before_numpy_or_pydantic(args):
    assert imported_by(*args, watched=("numpy", "pydantic", "pyarrow")) == {"code": 2, "heavy": []}


def test_the_command_listing_shows_each_commands_own_first_sentence():
    for name, (module, attribute, first_sentence) in COMMANDS.items():
        command = getattr(importlib.import_module(module, "msgnav_replay.cli"), attribute)
        assert command.name == name
        assert command.get_short_help_str(limit=1000) == first_sentence, name
    listing = CliRunner().invoke(main, ["--help"]).output
    assert "eval      Replay DATASET and run MSGNav on it." in listing


def test_an_embedded_provider_run_imports_no_litellm_cold_or_cached(tmp_path: Path):
    dataset = write_tiny_dataset(tmp_path / "ds")
    cache = tmp_path / "cache"
    common = ("eval", str(dataset), "--model", "local/oracle", "--cache-dir", str(cache), "--quiet")
    small = ("--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2")
    for name in ("cold", "cached"):
        assert imported_by(*common, *small, "--out", str(tmp_path / name)) == {"code": 0, "heavy": []}, name
    cold, cached = (
        json.loads((tmp_path / name / "summary.json").read_text())["vlm"] for name in ("cold", "cached")
    )
    assert cold["requests"] > 0 and cold["tokens_in"] > 0
    assert cached["requests"] == 0 and cached["cache_hits"] == cached["calls"] > 0
    assert (cached["tokens_in"], cached["tokens_out"]) == (cold["tokens_in"], cold["tokens_out"])


def test_local_token_counts_are_litellms_without_litellm():
    """The litellm-free counts of a local provider's request (prompt text, "Image i:" parts, JPEG data URLs
    of several sizes, a repair turn) and reply equal litellm's own counter's."""
    import cv2
    import litellm

    from msgnav_replay.vlm._accounting import image_tokens, local_prompt_tokens, local_text_tokens

    rng = np.random.default_rng(0)
    parts = [{"type": "text", "text": "Target: the chair next to the table\n" * 60 + "Object 3: chair\n"}]
    for index, (height, width) in enumerate(((32, 48), (512, 512), (600, 1000), (1700, 900)), start=1):
        pixels = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        jpeg = base64.b64encode(cv2.imencode(".jpg", pixels)[1].tobytes()).decode()
        url = {"url": f"data:image/jpeg;base64,{jpeg}"}
        parts += [{"type": "text", "text": f"Image {index}:"}, {"type": "image_url", "image_url": url}]
    messages = [
        {"role": "user", "content": parts},
        {"role": "assistant", "content": "Object 9"},
        {"role": "user", "content": "Object 9 is not listed; answer with a listed object."},
    ]
    for model in ("local/oracle", "local/semantic"):
        assert local_prompt_tokens("cl100k_base", messages) == litellm.token_counter(
            model=model, messages=messages
        )
        reply = "Object 3\nbecause it is the chair " * 80
        assert local_text_tokens("cl100k_base", reply) == litellm.token_counter(model=model, text=reply)
    # 512 x 512: no resize, 1 tile: 85 + 170; 1024 x 512 -> 1536 x 768: 3 x 2 tiles: 85 + 6 x 170
    assert (image_tokens(512, 512), image_tokens(1024, 512)) == (255, 1105)
    assert local_prompt_tokens("cl100k_base", [{"role": "user", "name": "x", "content": "hi"}]) is None
