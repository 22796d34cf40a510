"""litellm, imported on first use: requests to remote models, the preflight check of one, and litellm's
token counter and cost map need it; an embedded provider answering from the reply cache, and every command
that asks no model, never import it (nor the HTTP stack and pydantic models it brings, seconds of start-up).
``LITELLM_LOCAL_MODEL_COST_MAP`` is set by the package (``vlm/__init__``) before this can run."""

from __future__ import annotations

import threading
from types import ModuleType

_lock = threading.Lock()
_module: ModuleType | None = None


def load_litellm() -> ModuleType:
    """The litellm module, imported once (with its debug banners off)."""
    global _module
    with _lock:
        if _module is None:
            import litellm

            litellm.suppress_debug_info = True
            _module = litellm
        return _module
