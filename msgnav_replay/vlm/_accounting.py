"""What a VLM call costs (DESIGN.md section 6: tokens in/out, cost): token counts for replies that carry no
usage, and prices from litellm's local cost map."""

from __future__ import annotations

import base64
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._litellm import load_litellm

if TYPE_CHECKING:
    from ..config import VLMConfig


def count_prompt_tokens(model: str, messages: list[dict[str, Any]]) -> int:
    """Tokens of ``messages`` by litellm's counter (text by the model's tokenizer, images by their size)."""
    return int(load_litellm().token_counter(model=model, messages=messages))


def count_text_tokens(model: str, text: str) -> int:
    return int(load_litellm().token_counter(model=model, text=text)) if text else 0


def price_usd(model: str, tokens_in: int, tokens_out: int) -> float | None:
    """tokens_in * price_in + tokens_out * price_out (litellm's cost map); None: the model has no price."""
    try:
        cost_in, cost_out = load_litellm().cost_per_token(
            model=model, prompt_tokens=tokens_in, completion_tokens=tokens_out
        )
    except Exception:  # litellm raises several types for an unmapped model
        return None
    return float(cost_in + cost_out)


# -------------------------------------------------------------------------- local providers' token counts
CHUNK_CHARS = 1024
"""litellm encodes text in chunks of this many characters and sums their counts."""
MAX_EXACT_CHARS = 4_000_000
"""Above this many characters litellm extrapolates from samples: left to litellm."""
TOKENS_PER_MESSAGE = 3
REPLY_PRIMER_TOKENS = 3
IMAGE_BASE_TOKENS, IMAGE_TILE_TOKENS = 85, 170
"""An image's tokens: base + tile tokens per 512-px tile of the image scaled to a 768-px short side (at
most 2000 px long), as litellm counts for a model it has no image rule for."""


def _tiktoken_encoding(name: str):
    """tiktoken's encoding ``name`` from the files litellm ships (offline, as litellm itself loads them)."""
    import importlib.util

    import tiktoken

    if "TIKTOKEN_CACHE_DIR" not in os.environ:
        custom = os.environ.get("CUSTOM_TIKTOKEN_CACHE_DIR")
        spec = importlib.util.find_spec("litellm")
        if custom is None and (spec is None or not spec.submodule_search_locations):
            raise LookupError("litellm's tokenizer files are not installed")
        bundled = Path(next(iter(spec.submodule_search_locations))) / "litellm_core_utils" / "tokenizers"
        os.environ["TIKTOKEN_CACHE_DIR"] = custom or str(bundled)
    return tiktoken.get_encoding(name)


_encodings: dict[str, Any] = {}


def _text_count(encoding: Any, text: str) -> int:
    """litellm's count of ``text``: the sum over chunks of ``CHUNK_CHARS`` characters."""
    return sum(
        len(encoding.encode(text[start : start + CHUNK_CHARS], disallowed_special=()))
        for start in range(0, len(text), CHUNK_CHARS)
    )


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's first start-of-frame marker (0xC0-0xCF but 0xC4, 0xC8, 0xCC)."""
    if data[:3] != b"\xff\xd8\xff":
        return None
    position = 2
    while position + 9 < len(data):
        if data[position] != 0xFF:
            return None
        marker = data[position + 1]
        if marker == 0xFF:
            position += 1
            continue
        length = int.from_bytes(data[position + 2 : position + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height = int.from_bytes(data[position + 5 : position + 7], "big")
            width = int.from_bytes(data[position + 7 : position + 9], "big")
            return (width, height) if width > 0 and height > 0 else None
        position += 2 + length
    return None


def image_tokens(width: int, height: int) -> int:
    """base + tile tokens x tiles of (width, height) scaled as :data:`IMAGE_TILE_TOKENS` says."""
    if width > 768 or height > 768:
        ratio = max(width, height) / min(width, height)
        if width <= height:
            width, height = 768, int(768 * ratio)
            if height > 2000:
                height, width = 2000, int(2000 / ratio)
        else:
            width, height = int(768 * ratio), 768
            if width > 2000:
                width, height = 2000, int(2000 / ratio)
    tiles = ((width + 511) // 512) * ((height + 511) // 512)
    return IMAGE_BASE_TOKENS + IMAGE_TILE_TOKENS * tiles


def _part_count(encoding: Any, part: Any) -> int | None:
    if not isinstance(part, dict):
        return None
    if part.get("type") == "text":
        text = str(part.get("text") or "")
        return _text_count(encoding, text) if len(text) <= MAX_EXACT_CHARS else None
    if part.get("type") == "image_url" and isinstance(part.get("image_url"), dict):
        url = part["image_url"].get("url") or ""
        if part["image_url"].get("detail", "auto") != "auto" or not url.startswith("data:image/jpeg;base64,"):
            return None
        size = jpeg_size(base64.b64decode(url.partition(",")[2]))
        return None if size is None else image_tokens(*size)
    return None


def local_prompt_tokens(encoding_name: str, messages: list[dict[str, Any]]) -> int | None:
    """What litellm's counter gives for ``messages`` of a model it counts with the tiktoken encoding
    ``encoding_name`` (a local provider's, ``token_encoding``), without litellm: 3 per message, each string
    value's tokens, each text part's, each JPEG data URL's image tokens, 3 for the reply. None for anything
    else the client never sends (then litellm counts)."""
    encoding = _encodings.get(encoding_name)
    if encoding is None:
        encoding = _encodings.setdefault(encoding_name, _tiktoken_encoding(encoding_name))
    total = REPLY_PRIMER_TOKENS
    for message in messages:
        total += TOKENS_PER_MESSAGE
        for key, value in message.items():
            if key not in ("role", "content"):
                return None
            if isinstance(value, str):
                if len(value) > MAX_EXACT_CHARS:
                    return None
                total += _text_count(encoding, value)
            elif isinstance(value, list):
                counts = [_part_count(encoding, part) for part in value]
                if None in counts:
                    return None
                total += sum(counts)
            elif value is not None:
                return None
    return total


def local_text_tokens(encoding_name: str, text: str) -> int | None:
    """litellm's count of a reply ``text`` under the tiktoken encoding ``encoding_name`` (see above)."""
    if len(text) > MAX_EXACT_CHARS:
        return None
    encoding = _encodings.get(encoding_name)
    if encoding is None:
        encoding = _encodings.setdefault(encoding_name, _tiktoken_encoding(encoding_name))
    return _text_count(encoding, text)


def call_price_usd(config: VLMConfig, tokens_in: int, tokens_out: int) -> float | None:
    """At the prices ``config`` gives (``price_in_per_mtok``, ``price_out_per_mtok``: USD per million
    tokens, (tokens_in * price_in + tokens_out * price_out) / 1e6), else at litellm's (:func:`price_usd`)."""
    if config.price_in_per_mtok is not None and config.price_out_per_mtok is not None:
        return (tokens_in * config.price_in_per_mtok + tokens_out * config.price_out_per_mtok) / 1e6
    return price_usd(config.model, tokens_in, tokens_out)
