"""What a VLM call costs (DESIGN.md section 6: tokens in/out, cost): token counts for replies that carry no
usage, and prices from litellm's local cost map."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import litellm

if TYPE_CHECKING:
    from ..config import VLMConfig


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


def call_price_usd(config: VLMConfig, tokens_in: int, tokens_out: int) -> float | None:
    """At the prices ``config`` gives (``price_in_per_mtok``, ``price_out_per_mtok``: USD per million
    tokens, (tokens_in * price_in + tokens_out * price_out) / 1e6), else at litellm's (:func:`price_usd`)."""
    if config.price_in_per_mtok is not None and config.price_out_per_mtok is not None:
        return (tokens_in * config.price_in_per_mtok + tokens_out * config.price_out_per_mtok) / 1e6
    return price_usd(config.model, tokens_in, tokens_out)
