"""The VLM client: one call of MSGNav's VLM reasoning (supplementary "VLM Reasoning and Prompt") through
``litellm.completion`` (a ``local/`` model: its provider, :func:`._providers.complete_locally`), with the
reply cache, bounded retries, a concurrency cap, tolerant parsing, a bounded repair retry and the parser's
fallback.

One ``ask``:
1. messages = the system message (``VLMConfig.system_prompt``) if one is set, then one user message: the
   prompt text, then for each image a part "Image i:" and the JPEG (base64 data URL, MIME image/jpeg), or
   with ``VLMConfig.image_layout = "interleaved"`` each image after the line of the text that labels it;
2. the reply comes from the cache (key: ``_cache.reply_cache_key``) or from a request; one that fails
   in a way retrying cannot mend (``_preflight.unrecoverable_reason``: authentication, permission,
   unknown model, connection refused) is not retried, and a few in a row stop the run
   (``_preflight.FailureStreak``); one that fails with a rate limit, a 5xx, a timeout or a dropped
   connection is retried up to ``VLMConfig.max_retries`` times after
   ``backoff_s * 2**attempt * (1 + jitter)`` seconds, jitter in [0, 0.5) drawn from a generator seeded
   by the cache key (deterministic); at most ``max_concurrency`` requests are in flight per client;
   with a run's :class:`RequestLedger` (``_limits``), every request (retries included) first waits for
   its permit (rpm, tpm, a 429's Retry-After pausing the whole endpoint, the cost limit) and then
   settles what it cost;
3. the parser reads the reply; an invalid one gets up to ``repair_retries`` follow-up user messages that
   say what was wrong; still invalid, the parser's fallback decision is used;
4. a content-filter reply is a counted refusal: the fallback decision, never cached.
A request that still fails after its retries raises VLMError; a read-only cache miss raises
CacheMissError.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Any

import numpy as np

from ..config import VLMConfig
from ._accounting import call_price_usd, count_prompt_tokens, count_text_tokens
from ._cache import CachedReply, ReplyCache, reply_cache_key
from ._limits import LedgerHandle, wait_for_permit
from ._litellm import load_litellm
from ._parsing import Parser, ParseResult
from ._preflight import UNRECOVERABLE_STREAK, error_chain, unrecoverable_reason
from ._providers import (
    LocalProviderError,
    LocalReply,
    ProviderInfo,
    ProviderRequest,
    complete_locally,
    provider_info,
)
from ._templates import RenderedPrompt

logger = logging.getLogger("msgnav_replay.reasoning")


def retryable_errors() -> tuple[type[Exception], ...]:
    """Rate limits, 5xx, timeouts and dropped connections (a refused one is not retried: see ``_send``)."""
    litellm = load_litellm()
    return (
        litellm.RateLimitError,
        litellm.InternalServerError,
        litellm.ServiceUnavailableError,
        litellm.BadGatewayError,
        litellm.Timeout,
        litellm.APIConnectionError,
    )


MAX_JITTER = 0.5


class VLMError(RuntimeError):
    """A VLM request that failed after its retries (or could not be retried); names template and model."""

    def __init__(self, template: str, model: str, message: str, *, attempts: int) -> None:
        super().__init__(f"VLM call '{template}' to {model} failed after {attempts} attempt(s): {message}")
        self.template = template
        self.model = model
        self.attempts = attempts


@dataclass
class VLMAnswer:
    """One VLM question's outcome and its accounting."""

    template: str
    model: str
    decision: Any
    """The parsed decision, or the parser's fallback (``fallback_used``)."""
    valid: bool
    raw_replies: list[str]
    """Every reply text in order: the first answer, then the answers to repair requests."""
    invalid_count: int
    repair_count: int
    fallback_used: bool
    refused: bool
    """The model's content filter refused (counted; the fallback decision is used; not cached)."""
    cache_hit: bool
    """Every reply came from the cache: nothing was sent."""
    cache_hits: int
    requests_made: int
    """HTTP (or local provider) requests sent, retries included."""
    transient_retries: int
    tokens_in: int
    tokens_out: int
    """Summed over the replies (from usage, else litellm's token counter); the same cold or warm."""
    images_sent: int
    """Images in the prompt (the paper's images per query)."""
    latency_s: float
    cost_usd: float | None
    """Price of the replies from litellm's cost map (the same cold or warm); None when unknown."""
    problem: str | None = None
    """The parser's last complaint when the answer stayed invalid."""
    dropped_ids: tuple[int, ...] = ()
    error: str | None = None
    cache_keys: list[str] = field(default_factory=list)


@dataclass
class _Reply:
    text: str
    refused: bool
    cached: CachedReply | None
    from_cache: bool
    key: str


_IMAGE_LINE = re.compile(r"^[ \t]*Image (\d+)\b.*$\n?", re.MULTILINE)


def interleaved_segments(text: str, images: int) -> tuple[list[tuple[str, int]], str, list[int]]:
    """``text`` cut after the first line that starts with "Image i" for each image i in 1..``images`` (in
    the order such lines come), each piece with the image that follows it; the text after the last cut;
    and the images no line starts with, in order."""
    segments: list[tuple[str, int]] = []
    start = 0
    for match in _IMAGE_LINE.finditer(text):
        index = int(match.group(1))
        if 1 <= index <= images and index not in {i for _, i in segments}:
            segments.append((text[start : match.end()], index))
            start = match.end()
    placed = {index for _, index in segments}
    return segments, text[start:], [i for i in range(1, images + 1) if i not in placed]


def _user_content(prompt: RenderedPrompt, *, inline_images: bool, layout: str) -> list[dict[str, Any]]:
    """The user message's parts (``VLMConfig.image_layout``): the prompt text, then "Image i:" and each
    image; or, interleaved, each image after the line that labels it (:func:`interleaved_segments`). An
    image is a data URL, or (for the cache key) its sha256."""

    def image(position: int) -> dict[str, Any]:
        picture = prompt.images[position - 1]
        reference = {"url": picture.data_url} if inline_images else {"sha256": picture.sha256}
        return {"type": "image_url", "image_url": reference}

    if layout == "interleaved":
        segments, rest, unlabelled = interleaved_segments(prompt.text, len(prompt.images))
        parts = [part for text, index in segments for part in ({"type": "text", "text": text}, image(index))]
        parts += [{"type": "text", "text": rest}] if rest else []
    else:
        parts, unlabelled = [{"type": "text", "text": prompt.text}], list(range(1, len(prompt.images) + 1))
    for position in unlabelled:
        parts += [{"type": "text", "text": f"Image {position}:"}, image(position)]
    return parts


def _opening(prompt: RenderedPrompt, config: VLMConfig, *, inline_images: bool) -> list[dict[str, Any]]:
    """The first request's messages: the system message (``VLMConfig.system_prompt``) if any, then the
    user message of :func:`_user_content`."""
    system = [{"role": "system", "content": config.system_prompt}] if config.system_prompt else []
    content = _user_content(prompt, inline_images=inline_images, layout=config.image_layout)
    return [*system, {"role": "user", "content": content}]


def retry_after_s(headers: Mapping[str, str] | None, now: datetime | None = None) -> float | None:
    """The wait a server asks for: ``retry-after-ms`` / 1000, else ``retry-after`` in seconds or as an HTTP
    date (that date minus ``now``, at least 0); None when neither is there or readable."""
    if not headers:
        return None
    lowered = {str(name).lower(): str(value).strip() for name, value in headers.items()}
    try:
        if "retry-after-ms" in lowered:
            return max(0.0, float(lowered["retry-after-ms"]) / 1000.0)
        if "retry-after" not in lowered:
            return None
        value = lowered["retry-after"]
        try:
            return max(0.0, float(value))
        except ValueError:
            when = parsedate_to_datetime(value)
            return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())
    except (TypeError, ValueError):
        return None


def _response_headers(error: BaseException) -> Mapping[str, str] | None:
    """Headers of the HTTP response behind ``error`` (litellm keeps the provider's response), if any."""
    for link in error_chain(error):
        try:
            headers = getattr(getattr(link, "response", None), "headers", None)
        except Exception:  # some exception types raise on a missing response instead of returning None
            continue
        if headers:
            return headers
    return None


def backoff_delay(base_s: float, attempt: int, key: str) -> float:
    """base_s * 2**attempt * (1 + u), u ~ U[0, 0.5) from a generator seeded by (key, attempt)."""
    rng = np.random.default_rng([int(key[:16], 16), attempt])
    return float(base_s * 2**attempt * (1.0 + MAX_JITTER * rng.random()))


class VLMClient:
    """Asks one model (``VLMConfig.model``); ``ask`` may be called from several threads."""

    def __init__(
        self, config: VLMConfig, *, cache: ReplyCache | None = None, ledger: LedgerHandle | None = None
    ) -> None:
        self.config = config
        self.cache = cache
        self._semaphore = threading.BoundedSemaphore(max(1, int(config.max_concurrency)))
        self.provider: ProviderInfo = provider_info(config.model)
        """What the model declares (label, version, whether it may see ground truth)."""
        self._local = self.provider.local
        self._ledger = None if self._local else ledger
        """The run's shared limits and spending; a local provider is neither limited nor paid."""
        self._estimate = self._ledger is not None and self._ledger.limits().needs_estimates
        self.endpoint = config.api_base or config.model.split("/", 1)[0]
        """What a 429's pause holds: the server at ``api_base``, else the model's provider."""

    @property
    def sees_ground_truth(self) -> bool:
        """The model declared that it is given ground truth (an oracle); never true of a remote model."""
        return self.provider.sees_ground_truth

    @property
    def generation_parameters(self) -> dict[str, Any]:
        """What changes the output (and goes into the cache key)."""
        c = self.config
        return {"temperature": c.temperature, "top_p": c.top_p, "max_tokens": c.max_tokens, "seed": c.seed}

    def _api_key(self) -> str | None:
        if self.config.api_key_env:
            return os.environ.get(self.config.api_key_env)
        if (
            self.config.api_base
            and self.config.model.startswith("openai/")
            and not os.environ.get("OPENAI_API_KEY")
        ):
            return "no-key"  # a local OpenAI-compatible server needs none, the OpenAI SDK insists on one
        return None

    def _request_kwargs(self, messages: list[dict[str, Any]]) -> dict[str, Any]:
        """litellm's arguments for a remote model's request."""
        kwargs: dict[str, Any] = {
            "model": self.config.model,
            "messages": messages,
            "temperature": self.config.temperature,
            "top_p": self.config.top_p,
            "max_tokens": self.config.max_tokens,
            "timeout": self.config.timeout_s,
            "max_retries": 0,
            "drop_params": True,
        }
        if self.config.seed is not None:
            kwargs["seed"] = self.config.seed
        if self.config.api_base:
            kwargs["api_base"] = self.config.api_base
        api_key = self._api_key()
        if api_key is not None:
            kwargs["api_key"] = api_key
        return kwargs

    def _permit(self, messages: list[dict[str, Any]]) -> int | None:
        """Wait for the ledger's permit for one request of ``messages``; its ticket (None: no ledger).
        Tokens and cost are estimated only under a tpm or cost limit: prompt tokens + max_tokens."""
        if self._ledger is None:
            return None
        tokens, cost = 0, 0.0
        if self._estimate:
            prompt_tokens, most_out = count_prompt_tokens(self.config.model, messages), self.config.max_tokens
            tokens = prompt_tokens + most_out
            cost = call_price_usd(self.config, prompt_tokens, most_out) or 0.0
        return wait_for_permit(self._ledger, self.endpoint, tokens, cost)

    def _settle(self, ticket: int | None, cost_usd: float | None) -> None:
        if ticket is not None and self._ledger is not None:
            self._ledger.settle(ticket, cost_usd or 0.0)

    def _send(
        self, kwargs: dict[str, Any], key: str, template: str, counters: dict[str, int]
    ) -> tuple[Any, int | None]:
        """One completion from a remote model (litellm) with bounded retries on transient errors, and the
        ledger ticket the caller settles with its cost; a None response means a content-filter refusal."""
        litellm = load_litellm()
        attempts = self.config.max_retries + 1
        for attempt in range(attempts):
            ticket = self._permit(kwargs["messages"])
            try:
                with self._semaphore:
                    counters["requests"] += 1
                    response = litellm.completion(**kwargs)
                UNRECOVERABLE_STREAK.reset()
                return response, ticket
            except litellm.ContentPolicyViolationError:
                return None, ticket
            except Exception as error:  # classified below: litellm raises many types
                self._settle(ticket, 0.0)  # a failed request costs nothing
                unrecoverable = unrecoverable_reason(error, self.config)
                if unrecoverable is not None:  # not retried; enough in a row stop the run
                    UNRECOVERABLE_STREAK.failed(unrecoverable)
                    raise VLMError(
                        template, self.config.model, unrecoverable, attempts=attempt + 1
                    ) from error
                if not isinstance(error, retryable_errors()):
                    raise VLMError(
                        template, self.config.model, f"{type(error).__name__}: {error}", attempts=attempt + 1
                    ) from error
                if attempt + 1 == attempts:
                    raise VLMError(
                        template, self.config.model, f"{type(error).__name__}: {error}", attempts=attempts
                    ) from error
                delay = backoff_delay(self.config.backoff_s, attempt, key)
                asked = retry_after_s(_response_headers(error))
                if asked is not None:
                    asked = min(asked, self.config.max_retry_after_s)
                    delay = max(delay, asked)
                    if self._ledger is not None and isinstance(error, litellm.RateLimitError):
                        self._ledger.pause(self.endpoint, asked)
                counters["retries"] += 1
                logger.warning(
                    "%s: %s (%s); retry %d/%d in %.2f s",
                    template,
                    self.config.model,
                    type(error).__name__,
                    attempt + 1,
                    self.config.max_retries,
                    delay,
                )
                time.sleep(delay)
        raise AssertionError("unreachable")

    def _send_local(
        self,
        messages: list[dict[str, Any]],
        request: ProviderRequest,
        template: str,
        counters: dict[str, int],
    ) -> LocalReply:
        """One request to the local provider (in the place of ``_send``: counted, under the concurrency cap;
        a provider's failure is not retried)."""
        with self._semaphore:
            counters["requests"] += 1
            try:
                answer = complete_locally(
                    self.config.model, messages, request, token_encoding=self.provider.token_encoding
                )
            except LocalProviderError as error:
                raise VLMError(template, self.config.model, str(error), attempts=1) from error
        UNRECOVERABLE_STREAK.reset()
        return answer

    def _local_request(self, prompt: RenderedPrompt, provider_context: Any) -> ProviderRequest | None:
        """What a local provider reads besides the messages; None for a remote model."""
        if not self._local:
            return None
        return ProviderRequest(
            template=prompt.template, variables=prompt.provider_variables(), context=provider_context
        )

    def _key(
        self, keyed: list[dict[str, Any]], local_request: ProviderRequest | None, epoch: int | None = None
    ) -> str:
        key_context = None
        if local_request is not None:
            key_context = {**local_request.key_material(), "provider_version": self.provider.version}
        return reply_cache_key(
            model=self.config.model,
            api_base=None if self._local else self.config.api_base,
            parameters=self.generation_parameters,
            messages=keyed,
            local_context=key_context,
            epoch=self.config.epoch if epoch is None else epoch,
        )

    def cache_key(
        self, prompt: RenderedPrompt, *, provider_context: Any = None, epoch: int | None = None
    ) -> str:
        """The cache key of the first request ``ask(prompt)`` would send (repairs extend the messages); with
        ``epoch``, the key that request has in that epoch rather than in this client's."""
        keyed = _opening(prompt, self.config, inline_images=False)
        return self._key(keyed, self._local_request(prompt, provider_context), epoch)

    def _reply(
        self,
        conversation: list[dict[str, Any]],
        keyed: list[dict[str, Any]],
        prompt: RenderedPrompt,
        local_request: ProviderRequest | None,
        counters: dict[str, int],
    ) -> _Reply:
        """The reply to ``conversation`` (``keyed``: the same with image hashes): cache, else a request."""
        key = self._key(keyed, local_request)
        if self.cache is not None:
            cached = self.cache.lookup(key, template=prompt.template, prompt=prompt.text)
            if cached is not None:
                return _Reply(cached.text, False, cached, True, key)
        started = time.time()
        if local_request is not None:
            answer = self._send_local(conversation, local_request, prompt.template, counters)
            text, finish_reason, cost = answer.text, "stop", 0.0
            tokens_in, tokens_out = answer.tokens_in, answer.tokens_out
        else:
            kwargs = self._request_kwargs(conversation)
            response, ticket = self._send(kwargs, key, prompt.template, counters)
            cost: float | None = 0.0
            try:
                choice = response.choices[0] if response is not None and response.choices else None
                if response is None or (choice is not None and choice.finish_reason == "content_filter"):
                    return _Reply("", True, None, False, key)
                text = (choice.message.content if choice is not None else None) or ""
                finish_reason = choice.finish_reason if choice is not None else None
                usage = getattr(response, "usage", None)
                tokens_in = int(getattr(usage, "prompt_tokens", 0) or 0) or count_prompt_tokens(
                    self.config.model, conversation
                )
                tokens_out = int(getattr(usage, "completion_tokens", 0) or 0) or count_text_tokens(
                    self.config.model, text
                )
                cost = call_price_usd(self.config, tokens_in, tokens_out)
            finally:
                self._settle(ticket, cost)
        reply = CachedReply(
            text=text,
            finish_reason=finish_reason,
            tokens_in=tokens_in,
            tokens_out=tokens_out,
            cost_usd=cost,
            template=prompt.template,
            model=self.config.model,
            created=started,
        )
        if self.cache is not None:
            self.cache.store(key, reply)
        return _Reply(text, False, reply, False, key)

    def ask(self, prompt: RenderedPrompt, parser: Parser, *, provider_context: Any = None) -> VLMAnswer:
        """Ask ``prompt`` and parse with ``parser(text, prompt.context)`` (steps: the module docstring).

        Args:
            prompt: from ``render_prompt``.
            parser: one of ``_parse``'s parsers, or any with their contract (invalid results carry the
                fallback).
            provider_context: a typed record for embedded local providers only (``ProviderRequest.context``;
                e.g. the oracle's ground truth); never sent to remote models.

        Raises:
            VLMError: a request failed after its retries, or failed in a way that is not retried.
            CacheMissError: the cache is read-only and has no reply for this call.
        """
        started = time.perf_counter()
        local_request = self._local_request(prompt, provider_context)
        conversation: list[dict[str, Any]] = _opening(prompt, self.config, inline_images=True)
        keyed: list[dict[str, Any]] = _opening(prompt, self.config, inline_images=False)
        counters = {"requests": 0, "retries": 0}
        replies: list[_Reply] = []
        invalid = repairs = 0
        result: ParseResult | None = None
        refused = False
        while True:
            try:
                reply = self._reply(conversation, keyed, prompt, local_request, counters)
            except LocalProviderError as error:  # an unknown or unbuildable provider, before any request
                raise VLMError(prompt.template, self.config.model, str(error), attempts=0) from error
            replies.append(reply)
            if reply.refused:
                refused = True
                result = parser("", prompt.context)
                logger.warning(
                    "%s: %s refused (content filter); fallback %r",
                    prompt.template,
                    self.config.model,
                    result.decision,
                )
                break
            result = parser(reply.text, prompt.context)
            if result.dropped_ids:
                logger.info("%s: dropped ids not shown: %s", prompt.template, list(result.dropped_ids))
            if result.valid:
                break
            invalid += 1
            logger.warning("%s: invalid answer %r: %s", prompt.template, reply.text[:200], result.problem)
            if repairs >= self.config.repair_retries:
                logger.warning(
                    "%s: fallback %r after %d repair(s)", prompt.template, result.decision, repairs
                )
                break
            repairs += 1
            follow_up = [
                {"role": "assistant", "content": reply.text},
                {
                    "role": "user",
                    "content": f"Your previous answer could not be used: "
                    f"{'it was empty' if not reply.text.strip() else result.problem}. "
                    "Answer again in the required format.",
                },
            ]
            conversation += follow_up
            keyed += follow_up
        answered = [r.cached for r in replies if r.cached is not None]
        costs = [r.cost_usd for r in answered]
        return VLMAnswer(
            template=prompt.template,
            model=self.config.model,
            decision=result.decision,
            valid=result.valid and not refused,
            raw_replies=[r.text for r in replies if not r.refused],
            invalid_count=invalid,
            repair_count=repairs,
            fallback_used=refused or not result.valid,
            refused=refused,
            cache_hit=all(r.from_cache for r in replies),
            cache_hits=sum(r.from_cache for r in replies),
            requests_made=counters["requests"],
            transient_retries=counters["retries"],
            tokens_in=sum(r.tokens_in for r in answered),
            tokens_out=sum(r.tokens_out for r in answered),
            images_sent=len(prompt.images),
            latency_s=time.perf_counter() - started,
            cost_usd=None if any(c is None for c in costs) else float(sum(costs)),
            problem=None
            if result.valid and not refused
            else (result.problem or "refused by the content filter"),
            dropped_ids=result.dropped_ids,
            error="refused by the content filter" if refused else None,
            cache_keys=[r.key for r in replies],
        )
