"""The VLM client over the real litellm HTTP path (``openai/<name>`` against a scripted local server) and
through an embedded local provider: faults survived and counted, usage recorded, repairs, fallbacks,
refusals, the concurrency cap, and a warm re-run that sends nothing."""

from __future__ import annotations

import threading
from datetime import UTC, datetime
from types import SimpleNamespace

import numpy as np
import pytest
from _openai_server import (
    IMAGE_TOKENS,
    OpenAIServer,
    Scripted,
    content_filtered,
    dropped,
    empty,
    free_port,
    policy_violation,
    rate_limited,
    reply,
    server_error,
    slower_than_timeout,
    usage_for,
)

from msgnav_replay.config import PromptConfig, VLMConfig
from msgnav_replay.reasoning import CONTINUE_EXPLORATION, TargetDecision, parse_find_target, parse_yes_no
from msgnav_replay.vlm import (
    CacheMissError,
    LocalProviderError,
    PromptImageInput,
    ProviderRequest,
    ReplyCache,
    VLMClient,
    VLMError,
    VLMUnrecoverableError,
    count_prompt_tokens,
    count_text_tokens,
    price_usd,
    register_local_provider,
    render_prompt,
    unregister_local_provider,
)
from msgnav_replay.vlm import _client as client_module
from msgnav_replay.vlm._client import _opening, interleaved_segments, retry_after_s

MODEL = "openai/scripted-vlm"


@pytest.fixture(scope="module")
def server():
    with OpenAIServer(default=reply("Object 5")) as running:
        yield running


@pytest.fixture(autouse=True)
def fresh_server(server):
    server.reset(default=reply("Object 5"))


def config_for(server: OpenAIServer, **overrides) -> VLMConfig:
    values = {
        "model": MODEL,
        "api_base": server.base_url,
        "backoff_s": 0.001,
        "timeout_s": 2.0,
        "max_retries": 2,
    }
    return VLMConfig(**{**values, **overrides})


def find_target_prompt(goal_text: str = "sofa", pixel: int = 40):
    variables = {
        "goal": {"type": "object", "text": goal_text},
        "objects": [
            {"id": 5, "category": "sofa", "room": None, "position": [1.0, 0.4, 2.0]},
            {"id": 8, "category": "tv", "room": None, "position": [3.0, 1.0, 2.0]},
        ],
        "edges": [],
        "images": [{"index": 1, "objects": [{"id": 5, "category": "sofa"}]}],
        "relations": [],
        "views": [],
        "memory": [],
        "allow_new_category": True,
        "step": {"number": 1, "max": 50},
    }
    image = PromptImageInput(np.full((32, 32, 3), pixel, np.uint8), "key image")
    return render_prompt("find_target", variables, [image], PromptConfig(image_size=64))


OBJECT_5 = TargetDecision("object", object_id=5)


@pytest.mark.parametrize(
    "fault",
    [rate_limited(), server_error(), dropped(), slower_than_timeout("Object 5")],
    ids=["429-then-success", "500-then-success", "dropped-connection", "slower-than-timeout"],
)
def test_transient_faults_are_retried_and_counted(server, tmp_path, fault):
    server.push(fault)
    client = VLMClient(config_for(server), cache=ReplyCache(tmp_path))
    answer = client.ask(find_target_prompt(), parse_find_target)
    assert answer.decision == OBJECT_5 and answer.valid
    assert answer.requests_made == 2 and server.request_count == 2
    assert answer.transient_retries == 1
    assert answer.error is None


def test_usage_tokens_come_from_the_reply(server, tmp_path):
    prompt = find_target_prompt()
    answer = VLMClient(config_for(server), cache=ReplyCache(tmp_path)).ask(prompt, parse_find_target)
    expected = usage_for(server.bodies[0], "Object 5")
    # prompt words + IMAGE_TOKENS for the one image; "Object 5" is two words
    assert expected["prompt_tokens"] == len(prompt.text.split()) + len(["Image", "1:"]) + IMAGE_TOKENS
    assert (answer.tokens_in, answer.tokens_out) == (expected["prompt_tokens"], 2)
    assert answer.images_sent == 1
    assert answer.cost_usd is None  # litellm has no price for a local model name


def test_request_carries_the_images_as_jpeg_data_urls_and_the_parameters(server, tmp_path):
    VLMClient(config_for(server, temperature=0.2, seed=7), cache=ReplyCache(tmp_path)).ask(
        find_target_prompt(), parse_find_target
    )
    body = server.bodies[0]
    parts = body["messages"][0]["content"]
    assert [p["type"] for p in parts] == ["text", "text", "image_url"]
    assert parts[1]["text"] == "Image 1:"
    assert parts[2]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert (body["temperature"], body["seed"], body["max_tokens"]) == (0.2, 7, 256)
    assert "metadata" not in body  # provider context never reaches a remote model


def test_a_system_prompt_opens_the_messages_and_changes_the_cache_key(server, tmp_path):
    cache = ReplyCache(tmp_path)
    plain = VLMClient(config_for(server), cache=cache)
    system = VLMClient(config_for(server, system_prompt="You are an indoor agent."), cache=cache)
    system.ask(find_target_prompt(), parse_find_target)
    messages = server.bodies[0]["messages"]
    assert [m["role"] for m in messages] == ["system", "user"]
    assert messages[0]["content"] == "You are an indoor agent."
    assert plain.cache_key(find_target_prompt()) != system.cache_key(find_target_prompt())


def test_connection_refused_is_not_retried_and_names_the_url(tmp_path):
    cache = ReplyCache(tmp_path)
    base = f"http://127.0.0.1:{free_port()}/v1"  # nothing listens there
    config = VLMConfig(model=MODEL, api_base=base, backoff_s=0.001, max_retries=2)
    with pytest.raises(
        VLMError, match=r"'find_target' to openai/scripted-vlm failed after 1 attempt"
    ) as raised:
        VLMClient(config, cache=cache).ask(find_target_prompt(), parse_find_target)
    assert raised.value.attempts == 1
    assert f"{base} refused the connection" in str(raised.value)
    assert cache.stats().entries == 0


def test_missing_credentials_are_not_retried_and_name_the_variable(tmp_path, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    config = VLMConfig(model="openai/gpt-4o-2024-08-06", backoff_s=0.001, max_retries=2)
    with pytest.raises(VLMError, match=r"failed after 1 attempt") as raised:  # sent nowhere: no network
        VLMClient(config, cache=ReplyCache(tmp_path)).ask(find_target_prompt(), parse_find_target)
    assert "$OPENAI_API_KEY" in str(raised.value)


@pytest.mark.parametrize("status, words", [(401, "refused the API key"), (403, "denied permission")])
def test_authentication_and_permission_errors_are_not_retried(server, tmp_path, status, words):
    server.push(Scripted(status=status), reply("Object 5"))
    with pytest.raises(VLMError, match=words):
        VLMClient(config_for(server), cache=ReplyCache(tmp_path)).ask(find_target_prompt(), parse_find_target)
    assert server.request_count == 1


def test_unrecoverable_failures_in_a_row_stop_and_an_answer_ends_the_streak(server, tmp_path):
    client = VLMClient(config_for(server), cache=None)
    prompts = [find_target_prompt(f"target {i}") for i in range(6)]
    # 401, 401, answered, 401, 401: never 3 in a row; the third 401 in a row stops.
    server.push(*[Scripted(status=401)] * 2, reply("Object 5"), *[Scripted(status=401)] * 3)
    for prompt in prompts[:2]:
        with pytest.raises(VLMError):
            client.ask(prompt, parse_find_target)
    assert client.ask(prompts[2], parse_find_target).valid
    for prompt in prompts[3:5]:
        with pytest.raises(VLMError):
            client.ask(prompt, parse_find_target)
    with pytest.raises(VLMUnrecoverableError, match=r"refused the API key .*\(3 in a row\)"):
        client.ask(prompts[5], parse_find_target)
    assert server.request_count == 6


def test_persistent_5xx_raises_and_nothing_is_cached(server, tmp_path):
    server.push(server_error(), server_error(), server_error())
    cache = ReplyCache(tmp_path)
    with pytest.raises(VLMError, match="InternalServerError"):
        VLMClient(config_for(server), cache=cache).ask(find_target_prompt(), parse_find_target)
    assert server.request_count == 3
    assert cache.stats().entries == 0


def test_empty_content_gets_a_repair_request(server, tmp_path):
    server.push(empty(), reply("Object 8"))
    answer = VLMClient(config_for(server), cache=ReplyCache(tmp_path)).ask(
        find_target_prompt(), parse_find_target
    )
    assert answer.decision == TargetDecision("object", object_id=8)
    assert (answer.invalid_count, answer.repair_count, answer.requests_made) == (1, 1, 2)
    assert answer.raw_replies == ["", "Object 8"]
    follow_up = server.bodies[1]["messages"]
    assert [m["role"] for m in follow_up] == ["user", "assistant", "user"]
    assert "it was empty" in follow_up[2]["content"]


def test_prose_around_the_answer_is_accepted_without_repair(server, tmp_path):
    server.push(reply("Sure! I looked at every image.\n\n**Object 8**\n\nThe TV is on the wall."))
    answer = VLMClient(config_for(server), cache=ReplyCache(tmp_path)).ask(
        find_target_prompt(), parse_find_target
    )
    assert answer.decision == TargetDecision("object", object_id=8)
    assert (answer.invalid_count, answer.repair_count, answer.requests_made) == (0, 0, 1)


def test_an_id_that_was_not_shown_is_repaired(server, tmp_path):
    server.push(reply("Object 42"), reply("Object 5"))
    answer = VLMClient(config_for(server), cache=ReplyCache(tmp_path)).ask(
        find_target_prompt(), parse_find_target
    )
    assert answer.decision == OBJECT_5 and answer.valid and not answer.fallback_used
    assert (answer.invalid_count, answer.repair_count) == (1, 1)
    repair = server.bodies[1]["messages"][2]["content"]
    assert "Object 42 is not one of the objects shown (ids: 5, 8)" in repair


def test_still_invalid_after_the_repair_uses_the_fallback(server, tmp_path):
    server.push(reply("Object 42"), reply("Object 43"))
    answer = VLMClient(config_for(server, repair_retries=1), cache=ReplyCache(tmp_path)).ask(
        find_target_prompt(), parse_find_target
    )
    assert answer.decision == CONTINUE_EXPLORATION
    assert not answer.valid and answer.fallback_used
    assert (answer.invalid_count, answer.repair_count, answer.requests_made) == (2, 1, 2)
    assert "Object 43" in answer.problem


@pytest.mark.parametrize(
    "refusal", [content_filtered(), policy_violation()], ids=["filtered-reply", "http-400"]
)
def test_content_filter_is_a_counted_refusal_that_is_not_cached(server, tmp_path, refusal):
    server.push(refusal)
    cache = ReplyCache(tmp_path)
    answer = VLMClient(config_for(server), cache=cache).ask(find_target_prompt(), parse_find_target)
    assert answer.refused and answer.fallback_used and not answer.valid
    assert answer.decision == CONTINUE_EXPLORATION
    assert cache.stats().entries == 0
    again = VLMClient(config_for(server), cache=cache).ask(find_target_prompt(), parse_find_target)
    assert again.requests_made == 1 and not again.refused  # asked again, not replayed


def test_second_identical_run_sends_no_request(server, tmp_path):
    def run() -> list:
        client = VLMClient(config_for(server), cache=ReplyCache(tmp_path))
        return [client.ask(find_target_prompt(goal), parse_find_target) for goal in ("sofa", "tv", "bed")]

    server.push(
        rate_limited(),
        reply("Object 5"),
        reply("Object 42"),
        reply("Object 8"),
        reply("Continue Exploration"),
    )
    cold = run()
    cold_requests = server.request_count
    assert cold_requests == 5
    warm = run()
    assert server.request_count == cold_requests
    assert [a.requests_made for a in warm] == [0, 0, 0]
    assert all(a.cache_hit for a in warm) and not any(a.cache_hit for a in cold)
    assert [a.decision for a in warm] == [a.decision for a in cold]
    assert [a.raw_replies for a in warm] == [a.raw_replies for a in cold]
    assert [(a.tokens_in, a.tokens_out) for a in warm] == [(a.tokens_in, a.tokens_out) for a in cold]
    # the warm run replays the repair from the cache: one repair per run, one transient retry in the cold run
    answers = cold + warm
    counted = (
        len(answers),
        sum(a.requests_made for a in answers),
        sum(a.cache_hit for a in answers),
        sum(a.repair_count for a in answers),
        sum(a.transient_retries for a in answers),
    )
    assert counted == (6, 5, 3, 2, 1)


def test_read_only_cache_miss_names_the_call(server, tmp_path):
    client = VLMClient(config_for(server), cache=ReplyCache(tmp_path, "read-only"))
    prompt = find_target_prompt()
    with pytest.raises(CacheMissError, match=r"no reply for template 'find_target' \(key [0-9a-f]{64}\)"):
        client.ask(prompt, parse_find_target)
    assert server.request_count == 0


def test_concurrency_cap_bounds_requests_in_flight(server, tmp_path):
    # Each reply waits until another request is in flight beside it: the cap of 2 lets them through in
    # pairs (6 = 3 pairs), so 2 are in flight at once however slowly the threads start, and a third would
    # show in max_in_flight.
    together = threading.Barrier(2, timeout=600)
    server.reset(default=lambda body: (together.wait(), reply("Yes"))[1])
    client = VLMClient(config_for(server, max_concurrency=2, timeout_s=600), cache=ReplyCache(tmp_path))
    prompts = [find_target_prompt(pixel=value) for value in range(6)]
    threads = [threading.Thread(target=client.ask, args=(p, parse_yes_no)) for p in prompts]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert server.request_count == 6
    assert server.max_in_flight == 2


class ScriptedProvider:
    """Answers "Object <id>" with the id the provider context names; records what it received."""

    version = "1"

    def __init__(self) -> None:
        self.received: list[tuple[list, ProviderRequest]] = []

    def complete(self, messages, request):
        self.received.append((messages, request))
        return f"Object {request.context['target_id']}"


@pytest.fixture
def scripted_provider():
    provider = ScriptedProvider()
    register_local_provider("scripted", lambda: provider)
    yield provider
    unregister_local_provider("scripted")


def test_local_provider_gets_the_context_through_litellm(scripted_provider, tmp_path):
    client = VLMClient(VLMConfig(model="local/scripted"), cache=ReplyCache(tmp_path))
    prompt = find_target_prompt()
    answer = client.ask(prompt, parse_find_target, provider_context={"target_id": 8})
    assert answer.decision == TargetDecision("object", object_id=8)
    messages, request = scripted_provider.received[0]
    assert request == ProviderRequest("find_target", prompt.context, {"target_id": 8})
    assert messages[0]["content"][2]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert answer.tokens_in == count_prompt_tokens("local/scripted", messages)
    assert answer.tokens_out == count_text_tokens("local/scripted", "Object 8")
    assert answer.cost_usd == 0.0 and answer.requests_made == 1


def test_local_provider_context_is_part_of_the_cache_key(scripted_provider, tmp_path):
    client = VLMClient(VLMConfig(model="local/scripted"), cache=ReplyCache(tmp_path))
    prompt = find_target_prompt()
    first = client.ask(prompt, parse_find_target, provider_context={"target_id": 5})
    replay = client.ask(prompt, parse_find_target, provider_context={"target_id": 5})
    other_truth = client.ask(prompt, parse_find_target, provider_context={"target_id": 8})
    assert (first.requests_made, replay.requests_made, other_truth.requests_made) == (1, 0, 1)
    assert other_truth.decision == TargetDecision("object", object_id=8)
    assert len(scripted_provider.received) == 2


def test_failing_local_provider_is_not_retried(tmp_path):
    class Broken:
        def complete(self, messages, context):
            raise KeyError("target_id")

    register_local_provider("broken", Broken)
    try:
        client = VLMClient(VLMConfig(model="local/broken", max_retries=3, backoff_s=0.001))
        with pytest.raises(VLMError, match=r"failed after 1 attempt.*local provider 'local/broken' failed"):
            client.ask(find_target_prompt(), parse_find_target)
    finally:
        unregister_local_provider("broken")


def test_unknown_local_provider_is_reported_with_the_known_ones_before_any_question():
    with pytest.raises(LocalProviderError, match=r"no local provider 'local/nobody' \(known: .*local/oracle"):
        VLMClient(VLMConfig(model="local/nobody"))


def test_price_comes_from_litellms_cost_map():
    # gpt-4o-2024-08-06 lists $2.50 per million input and $10 per million output tokens:
    # 1000 * 2.5e-6 + 100 * 1e-5 = 0.0035
    assert price_usd("openai/gpt-4o-2024-08-06", 1000, 100) == pytest.approx(0.0035)
    assert price_usd("openai/scripted-vlm", 1000, 100) is None


@pytest.mark.parametrize(
    ("headers", "expected"),
    [
        ({"Retry-After": "3"}, 3.0),
        ({"retry-after": "0.5"}, 0.5),
        ({"retry-after-ms": "250", "Retry-After": "9"}, 0.25),  # the finer one wins
        ({"Retry-After": "Sat, 12 Dec 2026 10:00:07 GMT"}, 7.0),  # an HTTP date, 7 s after "now"
        ({"Retry-After": "Sat, 12 Dec 2026 09:59:00 GMT"}, 0.0),  # already past
        ({"Retry-After": "soon"}, None),
        ({"Content-Type": "application/json"}, None),
        (None, None),
    ],
)
def test_retry_after_reads_seconds_milliseconds_and_http_dates(headers, expected):
    now = datetime(2026, 12, 12, 10, 0, 0, tzinfo=UTC)
    assert retry_after_s(headers, now=now) == expected


@pytest.mark.parametrize(("asked", "expected_s"), [("0.2", 0.2), ("30", 0.5)], ids=["honoured", "capped"])
def test_a_429_waits_as_retry_after_asks_up_to_the_cap(server, tmp_path, monkeypatch, asked, expected_s):
    waits: list[float] = []
    monkeypatch.setattr(client_module.time, "sleep", waits.append)
    server.push(rate_limited(asked))
    config = config_for(server, backoff_s=0.001, max_retry_after_s=0.5)
    answer = VLMClient(config, cache=ReplyCache(tmp_path)).ask(find_target_prompt(), parse_find_target)
    assert answer.valid and answer.transient_retries == 1
    assert waits == [expected_s]  # the backoff alone would be about 1 ms


def test_interleaved_layout_puts_each_image_after_the_line_that_labels_it():
    text = (
        "Goal: a chair (Image 1)\nImages:\nImage 2: Object 4 (chair)\n  Image 3: none\nImage 2 again\nAnswer:"
    )
    segments, rest, unlabelled = interleaved_segments(text, 3)
    # "Image 1" is not at a line's start; image 2's first line, then image 3's (indented), cut the text
    assert segments == [
        ("Goal: a chair (Image 1)\nImages:\nImage 2: Object 4 (chair)\n", 2),
        ("  Image 3: none\n", 3),
    ]
    assert (rest, unlabelled) == ("Image 2 again\nAnswer:", [1])
    images = [SimpleNamespace(sha256=f"h{i}", data_url=f"u{i}") for i in (1, 2, 3)]
    prompt = SimpleNamespace(text=text, images=images)
    kinds = [
        part.get("text", part.get("image_url", {}).get("sha256"))
        for part in _opening(prompt, VLMConfig(image_layout="interleaved"), inline_images=False)[0]["content"]
    ]
    assert kinds == [segments[0][0], "h2", segments[1][0], "h3", rest, "Image 1:", "h1"]
    after = _opening(prompt, VLMConfig(), inline_images=True)[0]["content"]  # the default: text, then each
    assert [p.get("text", p.get("image_url", {}).get("url")) for p in after] == [
        text,
        "Image 1:",
        "u1",
        "Image 2:",
        "u2",
        "Image 3:",
        "u3",
    ]
