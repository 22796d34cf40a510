"""Where a run folder keeps each call's template variables and provider context: once by content hash, as
``contexts/SHA256.json.gz`` (``DecisionRecord.context_sha256`` names the file). Light (no record models), so
that ``prompts check --run`` reads them before any heavy import; ``RunFolder`` writes and reads them."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

CONTEXTS_DIR = "contexts"


def context_path(run_dir: Path, sha256: str) -> Path:
    """``RUN_DIR/contexts/SHA256.json.gz``."""
    return run_dir / CONTEXTS_DIR / f"{sha256}.json.gz"


def read_context(path: Path) -> dict[str, Any]:
    """A stored context: ``{"variables": ..., "provider_context": ...}``.

    Raises:
        FileNotFoundError: no such file.
        OSError, EOFError, ValueError: not gzip-compressed JSON.
    """
    return json.loads(gzip.decompress(path.read_bytes()))
