"""The run's shared request limits (vlm/_limits.py): the per-minute windows, the endpoint pause a 429 asks
for, the cost limit, the socket that shares one ledger with worker processes, and the client's use of it
over the real litellm HTTP path."""

from __future__ import annotations

import pickle
import threading
from collections import deque

import numpy as np
import pytest
from _openai_server import IMAGE_TOKENS, OpenAIServer, rate_limited, reply

from msgnav_replay.config import PromptConfig, VLMConfig
from msgnav_replay.reasoning import parse_yes_no
from msgnav_replay.vlm import (
    CostLimitReached,
    LedgerServer,
    Permit,
    PromptImageInput,
    RequestLedger,
    RequestLimits,
    VLMClient,
    count_prompt_tokens,
    price_usd,
    render_prompt,
)
from msgnav_replay.vlm import _limits as limits_module
from msgnav_replay.vlm._limits import window_wait_s

PRICED_MODEL = "openai/gpt-4o-2024-08-06"
"""Priced by litellm's cost map: $2.50 per million input tokens, $10 per million output tokens."""


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_window_wait_is_when_enough_of_the_oldest_entries_leave_the_minute():
    entries = deque([(0.0, 3.0), (10.0, 2.0), (20.0, 4.0)])  # 9 in the window at t = 30
    assert window_wait_s(entries, 1.0, 10.0, now=30.0) == 0.0  # 9 + 1 <= 10
    # 9 + 3 > 10; once the entry of t=0 leaves (at t=60), 6 + 3 <= 10: wait 60 - 30 = 30 s
    assert window_wait_s(entries, 3.0, 10.0, now=30.0) == 30.0
    # 9 + 6 > 10; without t=0: 6 + 6 > 10; without t=10 too: 4 + 6 <= 10 at t = 70: wait 40 s
    assert window_wait_s(entries, 6.0, 10.0, now=30.0) == 40.0
    # 12 alone is over the limit: it waits for an empty window, t = 20 + 60 = 80: 50 s
    assert window_wait_s(entries, 12.0, 10.0, now=30.0) == 50.0


def test_rpm_grants_at_most_the_limit_in_any_minute():
    clock = Clock()
    ledger = RequestLedger(RequestLimits(rpm=2), clock=clock)
    first = ledger.request("api", 0, 0.0)
    clock.now += 15
    second = ledger.request("api", 0, 0.0)
    assert first.ticket is not None and second.ticket is not None
    clock.now += 15  # 30 s after the first: two in the window already
    assert ledger.request("api", 0, 0.0) == Permit(wait_s=30.0)  # the first leaves the window at +60
    clock.now += 30
    assert ledger.request("api", 0, 0.0).ticket is not None
    assert ledger.status().requests == 3


def test_tpm_counts_each_requests_tokens():
    clock = Clock()
    ledger = RequestLedger(RequestLimits(tpm=1000), clock=clock)
    assert ledger.request("api", 700, 0.0).ticket is not None
    clock.now += 10
    assert ledger.request("api", 400, 0.0) == Permit(wait_s=50.0)  # 700 + 400 > 1000 until t0 + 60
    assert ledger.request("api", 300, 0.0).ticket is not None  # 700 + 300 <= 1000


def test_a_pause_holds_every_request_to_its_endpoint_only():
    clock = Clock()
    ledger = RequestLedger(RequestLimits(), clock=clock)
    ledger.pause("http://server-a/v1", 2.5)
    assert ledger.request("http://server-a/v1", 0, 0.0) == Permit(wait_s=2.5)
    assert ledger.request("http://server-b/v1", 0, 0.0).ticket is not None
    clock.now += 1.0
    ledger.pause("http://server-a/v1", 0.5)  # a shorter pause does not cut the longer one
    assert ledger.request("http://server-a/v1", 0, 0.0) == Permit(wait_s=1.5)
    clock.now += 1.5
    assert ledger.request("http://server-a/v1", 0, 0.0).ticket is not None


def test_the_cost_limit_counts_paid_and_in_flight_estimates_then_refuses_everything():
    ledger = RequestLedger(RequestLimits(max_cost_usd=1.0), paid_usd=0.25)
    first = ledger.request("api", 0, 0.5)  # 0.25 paid + 0.5 <= 1.0
    assert first.ticket is not None
    second = ledger.request("api", 0, 0.3)  # 0.25 + 0.5 in flight + 0.3 = 1.05 > 1.0
    assert second.refused is not None and "$1.0500" in second.refused
    ledger.settle(first.ticket, 0.1)  # it cost less than its estimate, but the run has stopped
    assert ledger.request("api", 0, 0.01).refused == second.refused
    status = ledger.status()
    assert status.paid_usd == pytest.approx(0.35) and status.in_flight == 0 and status.stopped


def test_waiting_for_a_permit_sleeps_as_told_and_raises_when_refused(monkeypatch):
    answers = iter([Permit(wait_s=0.7), Permit(wait_s=0.2), Permit(ticket=9)])
    sleeps: list[float] = []
    monkeypatch.setattr(limits_module.time, "sleep", sleeps.append)

    class Scripted:
        def request(self, endpoint, tokens, cost_usd):
            return next(answers)

    assert limits_module.wait_for_permit(Scripted(), "api", 0, 0.0) == 9
    assert sleeps == [0.7, 0.2]
    refused = RequestLedger(RequestLimits(max_cost_usd=0.0))
    with pytest.raises(CostLimitReached, match="past --max-cost"):
        limits_module.wait_for_permit(refused, "api", 0, 0.01)


def test_the_ledger_server_shares_one_ledger_with_unpickled_clients_in_many_threads():
    ledger = RequestLedger(RequestLimits(rpm=3))
    with LedgerServer(ledger) as server:
        client = pickle.loads(pickle.dumps(server.client()))  # as a worker process receives it
        permits: list[Permit] = []
        lock = threading.Lock()

        def ask() -> None:
            permit = client.request("api", 0, 0.0)
            with lock:
                permits.append(permit)

        threads = [threading.Thread(target=ask) for _ in range(5)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert client.limits() == RequestLimits(rpm=3)
        assert client.status().requests == 3
    assert sum(p.ticket is not None for p in permits) == 3
    assert sum(p.wait_s > 0 for p in permits) == 2
    assert ledger.status().requests == 3  # the driver's own object saw every grant


# ------------------------------------------------------------------------------------------------ the client
def verify_prompt(pixel: int = 10):
    variables = {"goal": {"type": "object", "text": "sofa"}, "candidate": {"id": 5, "category": "sofa"}}
    variables["views"] = [{"index": 1}]
    image = PromptImageInput(np.full((32, 32, 3), pixel, np.uint8), "view")
    return render_prompt("verify", variables, [image], PromptConfig(image_size=64))


class SpyLedger(RequestLedger):
    """A RequestLedger that records what the client asked of it."""

    def __init__(self, limits: RequestLimits, **options) -> None:
        super().__init__(limits, **options)
        self.asked: list[tuple[str, int, float]] = []
        self.pauses: list[tuple[str, float]] = []
        self.settled: list[float] = []

    def request(self, endpoint, tokens, cost_usd):
        self.asked.append((endpoint, tokens, cost_usd))
        return super().request(endpoint, tokens, cost_usd)

    def pause(self, endpoint, seconds):
        self.pauses.append((endpoint, seconds))
        super().pause(endpoint, seconds)

    def settle(self, ticket, cost_usd):
        self.settled.append(cost_usd)
        super().settle(ticket, cost_usd)


def test_a_429s_retry_after_pauses_the_endpoint_for_every_client(monkeypatch):
    # The ledger's clock moves only when a client sleeps, by what it sleeps: waits are exact, whatever the
    # machine's load.
    clock, waits = Clock(), []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        clock.now += seconds

    monkeypatch.setattr(limits_module.time, "sleep", sleep)
    with OpenAIServer(script=[rate_limited("0.4")], default=reply("Yes")) as server:
        config = VLMConfig(model="openai/scripted-vlm", api_base=server.base_url, backoff_s=0.001)
        ledger = SpyLedger(RequestLimits(), clock=clock)
        first = VLMClient(config, ledger=ledger)
        answer = first.ask(verify_prompt(), parse_yes_no)
        assert answer.valid and answer.transient_retries == 1
        assert ledger.pauses == [(server.base_url, 0.4)]
        assert waits == [0.4]  # the Retry-After (the 1 ms backoff is shorter); then the pause is over
        # Another episode's client, asking at once, is held too: its permit first says wait.
        other = VLMClient(config, ledger=ledger)
        ledger.pause(server.base_url, 60.0)
        monkeypatch.setattr(limits_module.time, "sleep", lambda s: (waits.append(s), ledger.stop("test")))
        with pytest.raises(CostLimitReached):
            other.ask(verify_prompt(pixel=20), parse_yes_no)
        assert waits == [0.4, pytest.approx(60.0)]
        assert server.request_count == 2  # the 429 and its retry; the held client sent nothing


def test_the_client_estimates_then_settles_what_each_request_cost():
    prompt = verify_prompt()
    with OpenAIServer(default=reply("Yes")) as server:
        config = VLMConfig(model=PRICED_MODEL, api_base=server.base_url, max_tokens=50)
        ledger = SpyLedger(RequestLimits(max_cost_usd=10.0))
        answer = VLMClient(config, ledger=ledger).ask(prompt, parse_yes_no)
        body = server.bodies[0]
    messages = body["messages"]
    prompt_tokens = count_prompt_tokens(PRICED_MODEL, messages)
    # estimate: prompt tokens by litellm's counter + max_tokens, at the model's price
    assert ledger.asked == [(server.base_url, prompt_tokens + 50, price_usd(PRICED_MODEL, prompt_tokens, 50))]
    # settled: the reply's usage (the test server: words of the prompt + IMAGE_TOKENS per image; "Yes" = 1)
    assert answer.tokens_out == 1 and answer.tokens_in > IMAGE_TOKENS
    assert ledger.settled == [pytest.approx(price_usd(PRICED_MODEL, answer.tokens_in, 1))]
    assert ledger.status().paid_usd == pytest.approx(answer.cost_usd) and ledger.status().in_flight == 0
