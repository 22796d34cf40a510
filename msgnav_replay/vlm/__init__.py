"""The plugin VLM layer: a question (Jinja template + images) to any VLM through litellm, with a disk reply
cache, and embedded local providers (``local/<name>`` models).

It knows nothing of MSGNav: templates, prompt images, the client (retries, backoff, concurrency cap,
repair re-asks through a caller's parser), a run's shared request limits and spending, the reply cache
(diskcache, JSON only) and the reply cassettes read in front of it, local providers, what a call costs,
and whether a model can be asked at all (the check before a run, the unrecoverable errors that stop one).
The MSGNav questions and their answer formats live in :mod:`msgnav_replay.reasoning`.
"""

import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")  # before litellm is imported: no network

from ._accounting import call_price_usd, count_prompt_tokens, count_text_tokens, price_usd  # noqa: E402
from ._cache import (  # noqa: E402
    CACHE_DIR_ENV,
    CACHE_POLICIES,
    CachedReply,
    CacheMissError,
    CachePolicy,
    CacheStats,
    NoPickleDisk,
    ReplyCache,
    ReplyStore,
    cache_dir_origin,
    default_cache_dir,
    open_cassette,
    open_reply_cache,
    open_reply_store,
    reply_cache_key,
    resolve_cache_dir,
)
from ._cassette import Cassette, CassetteEntry, CassetteError, NearestPrompt, write_cassette  # noqa: E402
from ._client import VLMAnswer, VLMClient, VLMError  # noqa: E402
from ._images import PromptImage, PromptImageInput, encode_prompt_image  # noqa: E402
from ._limits import (  # noqa: E402
    CostLimitReached,
    LedgerClient,
    LedgerHandle,
    LedgerServer,
    LedgerStatus,
    Permit,
    RequestLedger,
    RequestLimits,
)
from ._parsing import Parser, ParseResult  # noqa: E402
from ._preflight import (  # noqa: E402
    DEFAULT_STOP_AFTER,
    UNRECOVERABLE_STREAK,
    ModelUnavailableError,
    VLMUnrecoverableError,
    check_model,
    stop_after_unrecoverable,
)
from ._providers import (  # noqa: E402
    LocalProvider,
    LocalProviderError,
    ProviderInfo,
    ProviderRequest,
    get_local_provider,
    is_local_model,
    local_provider_names,
    model_prompt_tokens,
    provider_info,
    register_local_provider,
    unregister_local_provider,
)
from ._templates import (  # noqa: E402
    PromptError,
    RenderedPrompt,
    available_templates,
    check_image_indices,
    load_template_source,
    render_prompt,
    render_recorded_prompt,
    template_hashes,
)

__all__ = [
    "CACHE_DIR_ENV",
    "CACHE_POLICIES",
    "DEFAULT_STOP_AFTER",
    "UNRECOVERABLE_STREAK",
    "CacheMissError",
    "CachePolicy",
    "CacheStats",
    "CachedReply",
    "NoPickleDisk",
    "Cassette",
    "CassetteEntry",
    "CassetteError",
    "CostLimitReached",
    "LedgerClient",
    "LedgerHandle",
    "LedgerServer",
    "LedgerStatus",
    "LocalProvider",
    "LocalProviderError",
    "ModelUnavailableError",
    "NearestPrompt",
    "ParseResult",
    "Permit",
    "Parser",
    "PromptError",
    "PromptImage",
    "PromptImageInput",
    "ProviderInfo",
    "ProviderRequest",
    "RenderedPrompt",
    "ReplyCache",
    "ReplyStore",
    "RequestLedger",
    "RequestLimits",
    "VLMAnswer",
    "VLMClient",
    "VLMError",
    "VLMUnrecoverableError",
    "available_templates",
    "call_price_usd",
    "cache_dir_origin",
    "check_image_indices",
    "check_model",
    "count_prompt_tokens",
    "count_text_tokens",
    "default_cache_dir",
    "encode_prompt_image",
    "get_local_provider",
    "is_local_model",
    "load_template_source",
    "local_provider_names",
    "open_cassette",
    "open_reply_cache",
    "open_reply_store",
    "price_usd",
    "model_prompt_tokens",
    "provider_info",
    "register_local_provider",
    "render_prompt",
    "render_recorded_prompt",
    "reply_cache_key",
    "resolve_cache_dir",
    "stop_after_unrecoverable",
    "template_hashes",
    "unregister_local_provider",
    "write_cassette",
]
