"""A build's units as Ray tasks on a cluster (``datasets import goat-hm3d --executor ray``).

Each pending unit is one task of one CPU, in a worker process of its own (so that its peak memory is its
own), that converts it as a local worker process does (``_units.convert_unit``), at most ``workers`` at
once (default: the cluster's CPUs); frame events come back through a Ray queue to a thread of the driver,
and the first error stops the rest (units not started stay so; those running finish, their records kept
for the next run) and is raised as the unit raised it. The inputs and the output folder must be at the
same paths on every node (a network file system), and msgnav-replay installed there in the same version.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path

import ray
from ray.util.queue import Queue

from ._config import BuildConfig
from ._units import BuildUnit, FrameEvents, UnitResult, _QueueEvents, _relay, convert_unit


def convert_on_ray(
    pending: Sequence[BuildUnit],
    work: Path,
    config: BuildConfig,
    key: str,
    workers: int | None,
    results: dict[str, UnitResult],
    progress: Callable[[UnitResult], None] | None,
    frame_events: FrameEvents | None,
    address: str | None,
) -> None:
    """Convert ``pending`` as Ray tasks into ``results``. Joins the cluster at ``address`` (None:
    ``RAY_ADDRESS``, else a new local one) unless Ray is already initialised, and leaves it at the end if it
    joined."""
    joined = not ray.is_initialized()
    if joined:
        ray.init(address=address, include_dashboard=False, log_to_driver=True)
    try:
        at_once = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        events = Queue()
        relay = threading.Thread(target=_relay, args=(events, frame_events), daemon=True)
        relay.start()
        try:
            _run_tasks(pending, work, config, key, at_once, results, progress, _QueueEvents(events))
        finally:
            events.put(None)
            relay.join()
    finally:
        if joined:
            ray.shutdown()


def _run_tasks(
    pending: Sequence[BuildUnit],
    work: Path,
    config: BuildConfig,
    key: str,
    at_once: int,
    results: dict[str, UnitResult],
    progress: Callable[[UnitResult], None] | None,
    events: _QueueEvents,
) -> None:
    convert = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(convert_unit)
    waiting, running = deque(pending), {}
    while waiting or running:
        while waiting and len(running) < at_once:
            unit = waiting.popleft()
            running[convert.remote(unit, work, config, key, events)] = unit
        (ready, *_), _ = ray.wait(list(running), num_returns=1)
        running.pop(ready)
        try:
            result = ray.get(ready)
        except ray.exceptions.RayTaskError as error:
            if running:
                ray.wait(list(running), num_returns=len(running))
            raise error.cause if isinstance(error.cause, Exception) else error from None
        results[result.name] = result
        if progress is not None:
            progress(result)
