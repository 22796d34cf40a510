"""Episodes as Ray tasks on a cluster (``--executor ray [--ray-address ADDR]``).

P actors, each the :class:`EpisodeWorker` of a local worker process (one CPU, ``max_concurrency`` its share
of the N episodes in flight, so its episodes' VLM calls wait together), replay the episodes; every record
comes back to the driver, which writes the run folder as a local run does: the same files, resume and
results.

The reply cache and the prompt images stay on the driver's node: a :class:`RunHome` actor placed there
owns the cache folder, the run folder's ``images/`` and the run's RequestLedger (rpm, tpm, Retry-After
pauses, cost). Workers look replies up, store them, store images and ask permits through it, one small
call each, so the cache needs no shared file system (diskcache's SQLite is not safe on NFS), every reply
paid for on any node is in the driver's cache when the call returns, and a resumed run (or a local one)
finds it there. The dataset must be at the same path on every node (a network file system or a copy),
and msgnav-replay installed there in the same version.
"""

from __future__ import annotations

from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from ..eval import RunFolder
from ..processes import resolve_parallelism
from ..vlm import LedgerStatus, Permit, RequestLedger, RequestLimits, open_reply_store
from ._executors import worker_slots
from ._workers import EpisodeOutcome, EpisodeWorker, RunSetup


class RunHome:
    """The run's state on the driver's node (a Ray actor): reply cache folder, images, ledger."""

    def __init__(self, cache_dir: str | None, run_dir: str, limits: RequestLimits, paid_usd: float) -> None:
        self.ledger = RequestLedger(limits, paid_usd=paid_usd)
        self.replies = open_reply_store(cache_dir) if cache_dir else None
        self.folder = RunFolder(run_dir)

    def request(self, endpoint: str, tokens: int, cost_usd: float) -> Permit:
        return self.ledger.request(endpoint, tokens, cost_usd)

    def settle(self, ticket: int, cost_usd: float) -> None:
        self.ledger.settle(ticket, cost_usd)

    def pause(self, endpoint: str, seconds: float) -> None:
        self.ledger.pause(endpoint, seconds)

    def limits(self) -> RequestLimits:
        return self.ledger.limits()

    def status(self) -> LedgerStatus:
        return self.ledger.status()

    def stop(self, reason: str) -> None:
        self.ledger.stop(reason)

    def get(self, key: str) -> str | None:
        return self.replies.get(key) if self.replies is not None else None

    def set(self, key: str, value: str) -> None:
        if self.replies is not None:
            self.replies.set(key, value)

    def store_image(self, sha256: str, jpeg_bytes: bytes) -> None:
        self.folder.store_image(sha256, jpeg_bytes)


class HomeClient:
    """A worker's side of the :class:`RunHome` actor: its ledger (LedgerHandle), reply store (ReplyStore)
    and image store, each call waiting for the home's answer."""

    def __init__(self, home: Any) -> None:
        self.home = home

    def request(self, endpoint: str, tokens: int, cost_usd: float) -> Permit:
        return ray.get(self.home.request.remote(endpoint, tokens, cost_usd))

    def settle(self, ticket: int, cost_usd: float) -> None:
        ray.get(self.home.settle.remote(ticket, cost_usd))

    def pause(self, endpoint: str, seconds: float) -> None:
        ray.get(self.home.pause.remote(endpoint, seconds))

    def limits(self) -> RequestLimits:
        return ray.get(self.home.limits.remote())

    def get(self, key: str) -> str | None:
        return ray.get(self.home.get.remote(key))

    def set(self, key: str, value: str) -> None:
        ray.get(self.home.set.remote(key, value))

    def store_image(self, sha256: str, jpeg_bytes: bytes) -> None:
        ray.get(self.home.store_image.remote(sha256, jpeg_bytes))


def cluster_cpus() -> int:
    """The CPUs of the cluster joined (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class RayExecutor:
    """P EpisodeWorker actors on the cluster (default P: its CPUs), the RunHome on the driver's node.
    Joins the cluster at ``address`` (None: ``RAY_ADDRESS``, else a new local one) unless Ray is already
    initialised, and leaves it at the end if it joined."""

    def __init__(
        self,
        setup: RunSetup,
        *,
        concurrency: int | None,
        workers: int | None,
        limits: RequestLimits,
        paid_usd: float,
        address: str | None,
    ) -> None:
        self._setup, self._limits, self._paid = setup, limits, paid_usd
        self._address = address
        self._requested = (concurrency, workers)
        self._joined = False
        self.slots: list[int] = []
        self._home: Any = None
        self._actors: list[Any] = []
        self._in_flight: dict[Any, int] = {}

    def __enter__(self) -> RayExecutor:
        if not ray.is_initialized():
            ray.init(address=self._address, include_dashboard=False, log_to_driver=True)
            self._joined = True
        concurrency, workers = resolve_parallelism(*self._requested, cluster_cpus())
        self.slots = worker_slots(concurrency, workers)
        here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
        vlm = self._setup.config["vlm"]
        home_class = ray.remote(num_cpus=0, max_concurrency=max(8, 2 * concurrency))(RunHome)
        self._home = home_class.options(scheduling_strategy=here).remote(
            vlm["cache_dir"] if vlm["cache_policy"] != "off" else None,
            self._setup.run_dir,
            self._limits,
            self._paid,
        )
        client = HomeClient(self._home)
        self._actors = [
            ray.remote(num_cpus=1, max_concurrency=count)(EpisodeWorker).remote(
                self._setup, ledger=client, reply_store=client, store_image=client.store_image
            )
            for count in self.slots
        ]
        return self

    def submit(self, worker: int, episode_id: str) -> None:
        self._in_flight[self._actors[worker].run.remote(episode_id)] = worker

    def collect(self, timeout_s: float) -> list[tuple[int, EpisodeOutcome | Exception]]:
        if not self._in_flight:
            return []
        ready, rest = ray.wait(list(self._in_flight), num_returns=1, timeout=timeout_s)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        outcomes: list[tuple[int, EpisodeOutcome | Exception]] = []
        for reference in ready:
            worker = self._in_flight.pop(reference)
            try:
                outcomes.append((worker, ray.get(reference)))
            except Exception as error:  # the actor or its node failed (RayTaskError, RayActorError)
                outcomes.append((worker, error))
        return outcomes

    def ledger_status(self) -> LedgerStatus:
        return ray.get(self._home.status.remote())

    def stop(self, reason: str) -> None:
        ray.get(self._home.stop.remote(reason))

    def __exit__(self, *exc_info: object) -> None:
        for actor in self._actors:
            ray.kill(actor)
        if self._home is not None:
            ray.kill(self._home)
        if self._joined:
            ray.shutdown()
