"""A run's local worker processes: how many (:func:`resolve_parallelism`) and how they start.

Worker processes are forked from a forkserver that imported the worker's modules once (litellm above all:
about 8 s on a 2-core machine): ``eval`` starts that server (:func:`start_worker_server`) before it
imports them itself, so the two imports run at once on two cores and every worker starts ready. The
forkserver is a single-threaded process, so forking it is safe where forking the driver (its threads, its
thread pools) is not. Where there is no forkserver (Windows), workers are spawned and import on their own.

This module imports nothing of the replay, so that starting the server costs ``eval`` nothing.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
from multiprocessing import forkserver
from multiprocessing.context import BaseContext

WORKER_MODULE = "msgnav_replay.replay._workers"
"""What a worker process runs (``process_main``), preloaded by the forkserver with all it imports."""
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc's ``mallopt`` parameters (``malloc.h``)."""
REMOTE_MODEL_MODULES = ("litellm",)
"""What a worker process of a run with a remote model also needs (imported only for a remote model's first
request otherwise: seconds on every worker's critical path)."""


def available_cores() -> int:
    """CPU cores this process may use (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def resolve_parallelism(concurrency: int | None, workers: int | None, cores: int) -> tuple[int, int]:
    """(N, P): N = ``concurrency``, else ``workers``, else 1; P = ``workers``, else min(N, ``cores``).

    Raises:
        ValueError: P > N (a worker would have no episode).
    """
    episodes_in_flight = concurrency or workers or 1
    processes = workers or min(episodes_in_flight, max(1, cores))
    if processes > episodes_in_flight:
        raise ValueError(
            f"--workers {processes} is more than --concurrency {episodes_in_flight}: "
            "a worker would have no episode"
        )
    return episodes_in_flight, processes


def worker_context(*, remote_model: bool = False) -> BaseContext:
    """The multiprocessing context worker processes start in: the forkserver, preloading WORKER_MODULE (and
    REMOTE_MODEL_MODULES for a ``remote_model``'s run; the list a server started with is the one it keeps),
    where the platform has one, else spawn."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([WORKER_MODULE, *(REMOTE_MODEL_MODULES if remote_model else ())])
    return context


def start_worker_server(concurrency: int | None, workers: int | None, *, remote_model: bool = False) -> None:
    """Start the forkserver now (it imports WORKER_MODULE, and litellm for a ``remote_model``, while the
    caller goes on) when a local run of these options will have worker processes (P > 1,
    :func:`resolve_parallelism` on this machine's cores); nothing where workers are spawned, or for options
    the run will refuse. Idempotent."""
    try:
        _, processes = resolve_parallelism(concurrency, workers, available_cores())
    except ValueError:
        return
    context = worker_context(remote_model=remote_model)
    if processes > 1 and context.get_start_method() == "forkserver":
        forkserver.ensure_running()


BUILD_WORKER_MODULES = (
    "msgnav_replay.dataset.build._units",
    "msgnav_replay.dataset.sources.hm3d._import",
    "msgnav_replay.dataset.sources.scannet._import",
)
"""What a dataset build's worker process needs, preloaded by the forkserver (open3d, the readers)."""


def build_worker_context() -> BaseContext:
    """The multiprocessing context a dataset build's unit processes start in: the forkserver, preloading
    BUILD_WORKER_MODULES, where the platform has one, else spawn."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(BUILD_WORKER_MODULES))
    return context


def keep_freed_memory(mmap_threshold: int = 32 << 20, trim_threshold: int = 128 << 20) -> bool:
    """Ask glibc's allocator to serve blocks under ``mmap_threshold`` bytes from its heap and to give freed
    heap back to the system only past ``trim_threshold`` bytes, for this process.

    A replay makes and drops frame-sized arrays many times a frame (a 640x480 mask is 300 KB, one per
    detection). By default such a block is a fresh mapping, or heap that was just given back, and each of
    its pages faults in on first touch: a fifth of graph building's time at 640x480 (79 -> 97 frames/s in
    ``benchmarks/graph_build.py``). Kept, the memory is reused as it is. Returns whether the allocator took
    the settings (False where the C library is not glibc)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(
            libc.mallopt(M_MMAP_THRESHOLD, mmap_threshold) and libc.mallopt(M_TRIM_THRESHOLD, trim_threshold)
        )
    except (OSError, AttributeError):
        return False
