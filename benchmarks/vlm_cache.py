"""Cold versus warm reply cache on the real litellm HTTP path.

A local OpenAI-compatible server (tests/_openai_server.py) answers every request after 1 s. The same
run of 50 distinct find-target calls goes through ``VLMClient`` twice in this process, from a cold
cache and then warm, each on a pool of 10 threads with the client's concurrency cap at 10 (so the
cold run takes about 5 s, not 50 s). The warm run must send no request.

    python benchmarks/vlm_cache.py
    RESULT cold_s=<f> warm_s=<f> ratio=<f> warm_requests=<n>
"""

from __future__ import annotations

import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _openai_server import OpenAIServer, reply  # noqa: E402

from msgnav_replay.config import PromptConfig, VLMConfig  # noqa: E402
from msgnav_replay.reasoning import parse_find_target  # noqa: E402
from msgnav_replay.vlm import PromptImageInput, RenderedPrompt, ReplyCache, VLMClient, render_prompt  # noqa: E402

CALLS = 50
LATENCY_S = 1.0
CONCURRENCY = 10


def prompts(count: int) -> list[RenderedPrompt]:
    """``count`` distinct find-target prompts, each with two 512x512 images (seeded random pixels)."""
    rng = np.random.default_rng(0)
    rendered = []
    for call in range(count):
        images = [
            PromptImageInput(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), f"call {call} image {i}")
            for i in (1, 2)
        ]
        variables = {
            "goal": {"type": "description", "text": f"the chair number {call} next to the table"},
            "objects": [
                {"id": 5, "category": "chair", "room": "kitchen", "position": [1.0, 0.5, 2.0]},
                {"id": 8, "category": "table", "room": None, "position": [1.5, 0.7, 2.0]},
            ],
            "edges": [
                {"objects": [{"id": 5, "category": "chair"}, {"id": 8, "category": "table"}], "images": [1]}
            ],
            "images": [
                {"index": 1, "objects": [{"id": 5, "category": "chair"}, {"id": 8, "category": "table"}]}
            ],
            "relations": [],
            "views": [{"index": 2, "objects": [{"id": 8, "category": "table"}]}],
            "memory": [],
            "allow_new_category": True,
            "step": {"number": 1, "max": 50},
        }
        rendered.append(render_prompt("find_target", variables, images, PromptConfig()))
    return rendered


def timed_run(client: VLMClient, batch: list[RenderedPrompt]) -> tuple[float, list]:
    started = time.perf_counter()
    with ThreadPoolExecutor(max_workers=CONCURRENCY) as pool:
        answers = list(pool.map(lambda prompt: client.ask(prompt, parse_find_target), batch))
    return time.perf_counter() - started, answers


def main() -> None:
    batch = prompts(CALLS)
    with (
        OpenAIServer(default=reply("Object 5", delay_s=LATENCY_S)) as server,
        tempfile.TemporaryDirectory() as folder,
    ):
        config = VLMConfig(
            model="openai/bench-vlm", api_base=server.base_url, max_concurrency=CONCURRENCY, timeout_s=30.0
        )
        cold_s, cold = timed_run(VLMClient(config, cache=ReplyCache(folder)), batch)
        cold_requests = server.request_count
        warm_s, warm = timed_run(VLMClient(config, cache=ReplyCache(folder)), batch)
        warm_requests = server.request_count - cold_requests
    if [a.decision for a in warm] != [a.decision for a in cold] or not all(a.cache_hit for a in warm):
        raise SystemExit("warm run differs from the cold run")
    print(f"cold: {CALLS} calls, {cold_requests} requests, {cold_s:.3f} s ({CONCURRENCY} in flight)")
    print(f"warm: {CALLS} calls, {warm_requests} requests, {warm_s:.4f} s")
    ratio = cold_s / warm_s
    print(f"RESULT cold_s={cold_s:.3f} warm_s={warm_s:.4f} ratio={ratio:.1f} warm_requests={warm_requests}")


if __name__ == "__main__":
    main()
