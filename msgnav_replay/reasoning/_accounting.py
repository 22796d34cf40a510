"""Per-call accounting of VLM use (DESIGN.md section 6: VLM calls, tokens in/out, images per query, cost,
latency, cache hits, invalid answers): token counts when a reply has no usage, prices from litellm's
local cost map, and a thread-safe ledger that sums answers per template for the run summary.
"""

from __future__ import annotations

import threading
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import litellm

if TYPE_CHECKING:
    from ._client import VLMAnswer


def count_prompt_tokens(model: str, messages: list[dict[str, Any]]) -> int:
    """Tokens of ``messages`` by litellm's counter (text by the model's tokenizer, images by their size)."""
    return int(litellm.token_counter(model=model, messages=messages))


def count_text_tokens(model: str, text: str) -> int:
    return int(litellm.token_counter(model=model, text=text)) if text else 0


def price_usd(model: str, tokens_in: int, tokens_out: int) -> float | None:
    """tokens_in * price_in + tokens_out * price_out (litellm's cost map); None: the model has no price."""
    try:
        cost_in, cost_out = litellm.cost_per_token(
            model=model, prompt_tokens=tokens_in, completion_tokens=tokens_out
        )
    except Exception:  # litellm raises several types for an unmapped model
        return None
    return float(cost_in + cost_out)


@dataclass
class TemplateUsage:
    """Totals over the calls of one template."""

    calls: int = 0
    requests: int = 0
    cache_hits: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    images_sent: int = 0
    latency_s: float = 0.0
    cost_usd: float = 0.0
    unpriced_calls: int = 0
    """Calls whose model has no price in litellm's cost map (their cost is not in ``cost_usd``)."""
    invalid_answers: int = 0
    repairs: int = 0
    fallbacks: int = 0
    refusals: int = 0
    transient_retries: int = 0

    def add(self, answer: VLMAnswer) -> None:
        self.calls += 1
        self.requests += answer.requests_made
        self.cache_hits += int(answer.cache_hit)
        self.tokens_in += answer.tokens_in
        self.tokens_out += answer.tokens_out
        self.images_sent += answer.images_sent
        self.latency_s += answer.latency_s
        if answer.cost_usd is None:
            self.unpriced_calls += 1
        else:
            self.cost_usd += answer.cost_usd
        self.invalid_answers += answer.invalid_count
        self.repairs += answer.repair_count
        self.fallbacks += int(answer.fallback_used)
        self.refusals += int(answer.refused)
        self.transient_retries += answer.transient_retries


class UsageLedger:
    """Sums VLM answers per template; safe to ``record`` from several threads."""

    def __init__(self) -> None:
        self._by_template: dict[str, TemplateUsage] = {}
        self._lock = threading.Lock()

    def record(self, answer: VLMAnswer) -> None:
        with self._lock:
            self._by_template.setdefault(answer.template, TemplateUsage()).add(answer)

    def by_template(self) -> dict[str, TemplateUsage]:
        with self._lock:
            return {name: TemplateUsage(**asdict(usage)) for name, usage in sorted(self._by_template.items())}

    def total(self) -> TemplateUsage:
        total = TemplateUsage()
        for usage in self.by_template().values():
            for name, value in asdict(usage).items():
                setattr(total, name, getattr(total, name) + value)
        return total

    def summary(self) -> dict[str, Any]:
        """JSON-able {"total": {...}, "by_template": {name: {...}}}; images per call = images_sent / calls."""
        return {
            "total": asdict(self.total()),
            "by_template": {k: asdict(v) for k, v in self.by_template().items()},
        }
