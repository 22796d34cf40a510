"""Reading the provider context the agent sends to the embedded providers."""

from __future__ import annotations

from typing import Any


def int_keys(mapping: dict | None) -> dict[int, Any]:
    """A context mapping keyed by ids as JSON delivers them (strings), keyed by int; {} for None."""
    return {int(key): value for key, value in (mapping or {}).items()}
