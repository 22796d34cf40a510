"""Stage 4, reasoning: MSGNav's VLM questions (supplementary "VLM Reasoning and Prompt", prompts 1-4).

Prompts (Jinja templates), prompt images, the VLM client over litellm with its disk reply cache,
tolerant answer parsers, accounting, and embedded local providers (``local/<name>`` models).
"""

import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")  # before litellm is imported: no network

import litellm  # noqa: E402

litellm.suppress_debug_info = True

from ._accounting import TemplateUsage, UsageLedger, count_prompt_tokens, count_text_tokens, price_usd  # noqa: E402
from ._cache import (  # noqa: E402
    CACHE_DIR_ENV,
    CACHE_POLICIES,
    CachedReply,
    CacheMissError,
    CachePolicy,
    CacheStats,
    ReplyCache,
    reply_cache_key,
    resolve_cache_dir,
)
from ._client import VLMAnswer, VLMClient, VLMError, open_reply_cache  # noqa: E402
from ._images import PromptImage, PromptImageInput, encode_prompt_image  # noqa: E402
from ._parse import (  # noqa: E402
    CONTINUE_EXPLORATION,
    PARSERS,
    ParseResult,
    TargetDecision,
    parse_find_target,
    parse_frontier,
    parse_object_ids,
    parse_yes_no,
)
from ._providers import (  # noqa: E402
    LocalProvider,
    LocalProviderError,
    get_local_provider,
    is_local_model,
    local_provider_names,
    register_local_provider,
    unregister_local_provider,
)
from ._templates import (  # noqa: E402
    PromptError,
    RenderedPrompt,
    available_templates,
    load_template_source,
    render_prompt,
    template_hashes,
)
from .agent import (  # noqa: E402
    CallRecord,
    DecisionError,
    MSGNavAgent,
    StepInputs,
    StepOutcome,
    model_uses_ground_truth,
)
from .avu import VocabularyLog, VocabularyUpdate, adaptive_vocabulary_update  # noqa: E402
from .clr import DecisionMemory, MemoryEntry  # noqa: E402
from .kss import KeyImage, KeySubgraph, compress_graph, covered_graph, full_graph, key_subgraph  # noqa: E402

__all__ = [
    "CACHE_DIR_ENV",
    "CACHE_POLICIES",
    "CONTINUE_EXPLORATION",
    "PARSERS",
    "CacheMissError",
    "CachePolicy",
    "CacheStats",
    "CachedReply",
    "LocalProvider",
    "LocalProviderError",
    "ParseResult",
    "PromptError",
    "PromptImage",
    "PromptImageInput",
    "RenderedPrompt",
    "ReplyCache",
    "TargetDecision",
    "TemplateUsage",
    "UsageLedger",
    "VLMAnswer",
    "VLMClient",
    "VLMError",
    "available_templates",
    "count_prompt_tokens",
    "count_text_tokens",
    "encode_prompt_image",
    "get_local_provider",
    "is_local_model",
    "load_template_source",
    "local_provider_names",
    "open_reply_cache",
    "parse_find_target",
    "parse_frontier",
    "parse_object_ids",
    "parse_yes_no",
    "price_usd",
    "register_local_provider",
    "render_prompt",
    "reply_cache_key",
    "resolve_cache_dir",
    "template_hashes",
    "unregister_local_provider",
    "CallRecord",
    "DecisionError",
    "MSGNavAgent",
    "StepInputs",
    "StepOutcome",
    "model_uses_ground_truth",
    "VocabularyLog",
    "VocabularyUpdate",
    "adaptive_vocabulary_update",
    "DecisionMemory",
    "MemoryEntry",
    "KeyImage",
    "KeySubgraph",
    "compress_graph",
    "full_graph",
    "covered_graph",
    "key_subgraph",
]
