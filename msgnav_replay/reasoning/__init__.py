"""Stage 5, reasoning: MSGNav's modules over the scene graph (paper 3.3 and the supplementary's "VLM
Reasoning and Prompt"): Key Subgraph Selection (:mod:`.kss`), the Adaptive Vocabulary Update
(:mod:`.avu`), Closed-Loop Reasoning (:mod:`.clr`), the answer formats of prompts 1-4 (:mod:`._parse`)
and one decision step (:mod:`.agent`). The questions travel through :mod:`msgnav_replay.vlm`.
"""

from ._context import OracleTruth, QuestionContext, question_context_from_json, question_context_to_json
from ._parse import (
    CONTINUE_EXPLORATION,
    PARSERS,
    TargetDecision,
    declared_parser,
    parse_find_target,
    parse_frontier,
    parse_object_ids,
    parse_yes_no,
)
from .agent import (
    CallRecord,
    DecisionError,
    MSGNavAgent,
    StepInputs,
    StepOutcome,
    render_question,
)
from .avu import VocabularyLog, VocabularyUpdate, adaptive_vocabulary_update
from .clr import DecisionMemory, MemoryEntry
from .kss import KeyImage, KeySubgraph, compress_graph, covered_graph, full_graph, key_subgraph

__all__ = [
    "CONTINUE_EXPLORATION",
    "PARSERS",
    "CallRecord",
    "DecisionError",
    "DecisionMemory",
    "KeyImage",
    "KeySubgraph",
    "MSGNavAgent",
    "MemoryEntry",
    "OracleTruth",
    "QuestionContext",
    "StepInputs",
    "StepOutcome",
    "TargetDecision",
    "VocabularyLog",
    "VocabularyUpdate",
    "adaptive_vocabulary_update",
    "compress_graph",
    "covered_graph",
    "declared_parser",
    "full_graph",
    "key_subgraph",
    "parse_find_target",
    "parse_frontier",
    "parse_object_ids",
    "parse_yes_no",
    "question_context_from_json",
    "question_context_to_json",
    "render_question",
]
