"""The protocol check before two runs' numbers are put side by side, from their manifests alone.

Runs on different data cannot be compared: a different dataset hash or a different set of episodes (the
dataset fixes each episode's subtasks) refuses the comparison unless the user allows the mismatch (then
only the subtasks both runs hold are compared). Everything else a manifest records that can change a
result (the model and its generation settings, each template by hash, each configuration key, the mode,
the success distance, the perception plugin, the rooms' source, a success rule or protocol when the
manifest has one, the code's revision and the packages) is listed as what the comparison varies. A
manifest written before a field existed is compared with a note, not refused.

Only the standard library is used here, so a refusal costs no more than reading two JSON files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST_JSON = "manifest.json"

RUN_LOGISTICS = frozenset(
    {
        "command_line",
        "concurrency",
        "dataset_name",
        "dataset_path",
        "ended_at",
        "executor",
        "limits",
        "paid_usd",
        "started_at",
        "status",
        "tool",
        "workers",
    }
)
"""Manifest keys that say how a run was carried out, not what it measured (results are the same for any
concurrency, worker count or executor): never listed as varied."""

DATA_KEYS = ("dataset_hash", "episode_ids")
"""Manifest keys that must agree for a comparison: the data and the episodes (hence subtasks) run."""

PROTOCOL_KEYS = (
    "success_distance",
    "mode",
    "perception_plugin",
    "rooms",
    "success_rule",
    "protocol",
    "config",
)
"""Manifest keys of the evaluation protocol: a run without one of them (an older manifest) gets a note."""


class ProtocolMismatch(ValueError):
    """Two runs on different data: the message is one line naming what differs."""


@dataclass(frozen=True)
class ProtocolCheck:
    """What two manifests say about comparing their runs."""

    mismatch: str | None
    """One line naming what makes the data differ (dataset hash, episodes); None when they agree."""
    varies: list[str] = field(default_factory=list)
    """``key: A -> B`` for each other manifest value that differs (dotted keys: ``config.vvd.enabled``)."""
    notes: list[str] = field(default_factory=list)
    """Fields a manifest lacks (written before they were kept), compared without them."""


def read_manifest(run: str | Path) -> dict[str, Any]:
    """A run folder's ``manifest.json`` as a dict ({} when the folder has none)."""
    path = Path(run) / MANIFEST_JSON
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ProtocolMismatch(f"{path}: not valid JSON ({error})") from None
    if not isinstance(manifest, dict):
        raise ProtocolMismatch(f"{path}: must hold a JSON object")
    return manifest


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """A JSON object as {dotted key: leaf value}; lists are leaves."""
    if not isinstance(value, Mapping):
        return {prefix: value}
    flat: dict[str, Any] = {}
    for key in sorted(value):
        flat.update(flatten(value[key], f"{prefix}.{key}" if prefix else str(key)))
    return flat


def data_mismatch(a: Mapping[str, Any], b: Mapping[str, Any]) -> str | None:
    """Why two manifests' runs are on different data, in one line; None when their dataset hashes and
    episode lists agree (or a manifest lacks the field: see :func:`check_protocol`'s notes)."""
    problems = []
    if a.get("dataset_hash") and b.get("dataset_hash") and a["dataset_hash"] != b["dataset_hash"]:
        problems.append(f"dataset hash {a['dataset_hash'][:12]} != {b['dataset_hash'][:12]}")
    episodes_a, episodes_b = a.get("episode_ids"), b.get("episode_ids")
    if isinstance(episodes_a, list) and isinstance(episodes_b, list) and set(episodes_a) != set(episodes_b):
        only_a, only_b = sorted(set(episodes_a) - set(episodes_b)), sorted(set(episodes_b) - set(episodes_a))
        counts = f"{len(only_a)} only in A{_first(only_a)}, {len(only_b)} only in B{_first(only_b)}"
        problems.append(f"episodes differ ({counts})")
    return "; ".join(problems) or None


def varied_values(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """``key: A -> B`` for every flattened manifest value that differs, run logistics and the data keys
    left out, protocol keys first (a key one manifest lacks shows as ``-``)."""
    skipped = RUN_LOGISTICS | set(DATA_KEYS)
    flat_a = flatten({k: v for k, v in a.items() if k not in skipped})
    flat_b = flatten({k: v for k, v in b.items() if k not in skipped})
    keys = [k for k in sorted(set(flat_a) | set(flat_b)) if flat_a.get(k, _ABSENT) != flat_b.get(k, _ABSENT)]
    protocol = tuple(k for k in PROTOCOL_KEYS if k != "config")
    keys.sort(key=lambda k: (k.split(".")[0] not in protocol, k))
    return [f"{k}: {_shown(flat_a.get(k, _ABSENT))} -> {_shown(flat_b.get(k, _ABSENT))}" for k in keys]


def check_protocol(a: Mapping[str, Any], b: Mapping[str, Any]) -> ProtocolCheck:
    """The protocol check of run B's manifest against run A's (see the module docstring)."""
    notes = []
    for key in (*DATA_KEYS, *PROTOCOL_KEYS):
        missing = [side for side, manifest in (("A", a), ("B", b)) if key not in manifest]
        if missing and key not in ("success_rule", "protocol"):
            notes.append(f"run {' and '.join(missing)} records no {key} (an older manifest): not checked")
        elif len(missing) == 1:
            notes.append(f"only run {'B' if missing == ['A'] else 'A'} records a {key}")
    return ProtocolCheck(mismatch=data_mismatch(a, b), varies=varied_values(a, b), notes=notes)


_ABSENT = object()


def _shown(value: Any, limit: int = 40) -> str:
    """A manifest value in a varies line: ``-`` when absent, hashes cut to 12 characters, JSON otherwise."""
    if value is _ABSENT:
        return "-"
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    if isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value):
        return value[:12]
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _first(ids: list[str], shown: int = 3) -> str:
    """``: a, b, c, ...`` — the first few ids, for a mismatch line."""
    if not ids:
        return ""
    return ": " + ", ".join(ids[:shown]) + (", ..." if len(ids) > shown else "")
