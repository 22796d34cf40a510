"""Throughput against a slow VLM: a whole ``eval`` run's wall time against its latency floor.

A latency server started here on 127.0.0.1 (an OpenAI-compatible chat-completions endpoint) answers every
request after ``--latency`` seconds, by a policy read from the prompt's text (``--policy``, both by default):

- ``fixed``: kss_select the first listed object id; find_target "Object <id>" for the first listed object
  whose category the target line names, else "Continue Exploration"; explore_frontier the first frontier
  shown; verify "Yes" (a competent model: episodes end soon);
- ``hash``: every choice drawn from the sha256 of the prompt text, as an unpredictable model answers:
  kss_select each listed id kept by one bit; find_target one of the listed objects or "Continue
  Exploration"; explore_frontier one of the frontiers shown; verify "Yes" or "No".

Each run has a reply cache folder of its own (``--cache off`` asks every reply; the replay cache starts
empty). For each policy and concurrency N, ``msgnav-replay eval DATASET --model openai/latency-vlm
--api-base URL --concurrency N --cache off`` runs in a subprocess (the model goes through litellm's HTTP
path, as a hosted one would), and:

    floor_s = max(requests * latency / N, longest episode's requests * latency)
    efficiency = floor_s / wall_s
    rss_mb_per_episode = peak RSS of the eval's process tree (sampled every 0.2 s) / N

where ``requests`` are counted by the server (and must equal the run's ``vlm_requests``), and ``wall_s``
is the subprocess's wall time, start-up and report included. The target is efficiency >= 0.8.

    python benchmarks/throughput.py [DATASET] [--latency 2] [--concurrency 8 16 32] [--policy fixed hash]
        [-- EXTRA EVAL OPTIONS, e.g. --limit 8 for a shorter run]
    RESULT policy=<name> latency_s=<f> concurrency=<n> requests=<n> wall_s=<f> floor_s=<f> efficiency=<f>
           rss_mb_per_episode=<f>          (one line per policy and concurrency)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
MODEL = "openai/latency-vlm"


def prompt_text(body: dict[str, Any]) -> str:
    """The first user message's text parts (the rendered template)."""
    content = body["messages"][0]["content"]
    return content if isinstance(content, str) else "".join(p.get("text", "") for p in content)


def fixed_policy_answer(text: str) -> str:
    """The answer to a prompt, by the template its text shows (see the module docstring)."""
    if "Select the objects that are most informative" in text:
        listed = re.findall(r"^(\d+): ", text, re.M)
        return listed[0] if listed else "none"
    if "has the target been found" in text:
        target = re.search(r"^Target: (.*)$", text, re.M)
        for object_id, category in re.findall(r"^Object (\d+): (.+?)(?: at \(| \[|$)", text, re.M):
            if target and category.strip() in target.group(1):
                return f"Object {object_id}"
        return "Continue Exploration"
    if "do these observations show the target" in text:
        return "Yes"
    frontiers = re.findall(r"^Image \d+: Frontier (\d+)", text, re.M)
    return f"Frontier {frontiers[0] if frontiers else 1}"


def hash_policy_answer(text: str) -> str:
    """The answer to a prompt drawn from its sha256 (see the module docstring): the same prompt, the same
    answer; any two prompts, unrelated ones."""
    digest = int.from_bytes(hashlib.sha256(text.encode()).digest(), "big")
    if "Select the objects that are most informative" in text:
        listed = re.findall(r"^(\d+): ", text, re.M)
        kept = [object_id for bit, object_id in enumerate(listed) if digest >> (bit % 256) & 1]
        return "\n".join(kept) or "none"
    if "has the target been found" in text:
        listed = re.findall(r"^Object (\d+): ", text, re.M)
        choice = digest % (len(listed) + 1)
        return f"Object {listed[choice - 1]}" if choice else "Continue Exploration"
    if "do these observations show the target" in text:
        return "Yes" if digest & 1 else "No"
    frontiers = re.findall(r"^Image \d+: Frontier (\d+)", text, re.M)
    return f"Frontier {frontiers[digest % len(frontiers)] if frontiers else 1}"


POLICIES = {"fixed": fixed_policy_answer, "hash": hash_policy_answer}


class LatencyServer:
    """``with LatencyServer(2.0, policy) as server: ... server.base_url ... server.requests``"""

    def __init__(self, latency_s: float, policy=fixed_policy_answer) -> None:
        self.latency_s = latency_s
        self.policy = policy
        self.requests = 0
        self._lock = threading.Lock()
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler_class())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:
                return

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))) or b"{}")
                with server._lock:
                    server.requests += 1
                time.sleep(server.latency_s)
                text = server.policy(prompt_text(body))
                payload = json.dumps(
                    {
                        "id": "chatcmpl-latency",
                        "object": "chat.completion",
                        "created": 0,
                        "model": body.get("model", MODEL),
                        "choices": [
                            {
                                "index": 0,
                                "message": {"role": "assistant", "content": text},
                                "finish_reason": "stop",
                            }
                        ],
                        "usage": {"prompt_tokens": 1000, "completion_tokens": 3, "total_tokens": 1003},
                    }
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

        return Handler

    def __enter__(self) -> LatencyServer:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._server.shutdown()
        self._server.server_close()


def tree_rss_mb(pid: int) -> float:
    """Resident memory (MB) of ``pid`` and all its descendants, from /proc."""
    children: dict[int, list[int]] = {}
    rss_kb: dict[int, int] = {}
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:
            continue
        process = int(status.parent.name)
        children.setdefault(int(fields.get("PPid", "0")), []).append(process)
        rss_kb[process] = int(fields.get("VmRSS", "0 kB").split()[0])
    total, stack = 0, [pid]
    while stack:
        process = stack.pop()
        total += rss_kb.get(process, 0)
        stack.extend(children.get(process, []))
    return total / 1024.0


def run_eval(command: list[str], log: Path, *, cache_dir: Path) -> tuple[float, float]:
    """Run ``command`` with ``cache_dir`` as its cache folder, its output into ``log``; (wall seconds, peak
    RSS MB of its process tree). Raises on a non-zero exit."""
    env = {**os.environ, "MSGNAV_CACHE_DIR": str(cache_dir)}
    with log.open("w") as output:
        started = time.perf_counter()
        process = subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT, env=env)
        peak = 0.0
        while process.poll() is None:
            peak = max(peak, tree_rss_mb(process.pid))
            time.sleep(0.2)
        wall = time.perf_counter() - started
    if process.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {process.returncode}:\n{log.read_text()[-4000:]}")
    return wall, peak


def episode_requests(run: Path) -> Counter[str]:
    """Requests sent per episode, from the run's results.parquet."""
    table = pq.read_table(run / "results.parquet", columns=["episode_id", "vlm_requests"]).to_pylist()
    counts: Counter[str] = Counter()
    for row in table:
        counts[row["episode_id"]] += row["vlm_requests"]
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", nargs="?", default=str(ROOT / "datasets" / "sample"))
    parser.add_argument("--latency", type=float, default=2.0, help="seconds before every answer")
    parser.add_argument("--concurrency", type=int, nargs="+", default=[8, 16, 32])
    parser.add_argument("--policy", nargs="+", choices=sorted(POLICIES), default=["fixed", "hash"])
    parser.add_argument("extra", nargs="*", help="more eval options, after --")
    args = parser.parse_args()
    eval_bin = str(Path(sys.executable).parent / "msgnav-replay")
    with tempfile.TemporaryDirectory() as folder:
        for policy in args.policy:
            with LatencyServer(args.latency, POLICIES[policy]) as server:
                for concurrency in args.concurrency:
                    measure(
                        server, policy, concurrency, args, eval_bin, Path(folder) / f"{policy}-c{concurrency}"
                    )


def measure(server: LatencyServer, policy: str, concurrency: int, args, eval_bin: str, run: Path) -> None:
    """One run at ``concurrency`` in flight against ``server``; prints its RESULT line."""
    before = server.requests
    command = [eval_bin, "eval", args.dataset, "--model", MODEL, "--api-base", server.base_url]
    command += [
        "--cache",
        "off",
        "--out",
        str(run),
        "--quiet",
        "--concurrency",
        str(concurrency),
        *args.extra,
    ]
    wall, peak_mb = run_eval(command, run.with_suffix(".log"), cache_dir=run.with_suffix(".cache"))
    per_episode = episode_requests(run)
    requests = sum(per_episode.values())
    if requests != server.requests - before:
        raise RuntimeError(f"the run counts {requests} requests, the server {server.requests - before}")
    floor = max(requests * args.latency / concurrency, max(per_episode.values()) * args.latency)
    print(
        f"RESULT policy={policy} latency_s={args.latency:g} concurrency={concurrency} requests={requests} "
        f"wall_s={wall:.1f} floor_s={floor:.1f} efficiency={floor / wall:.3f} "
        f"rss_mb_per_episode={peak_mb / concurrency:.0f}",
        flush=True,
    )


if __name__ == "__main__":
    main()
