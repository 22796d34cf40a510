"""The configuration's fixed vocabularies: graph variants, questions, replay modes, cache policies, success
rules, the default protocol profile and error streak. Light (no pydantic, no numpy): the command line names
them in its options before anything heavy is imported; :mod:`msgnav_replay.config` builds on them."""

from __future__ import annotations

import typing
from typing import Literal

GraphVariant = Literal["m3dsg", "node-only", "text"]
"""Scene-graph variants (paper Table 4): image edges, no edges, text relations."""
GRAPH_VARIANTS: tuple[str, ...] = typing.get_args(GraphVariant)

QuestionTemplate = Literal["kss_select", "find_target", "explore_frontier", "verify"]
"""MSGNav's four VLM questions (supplementary prompts 1-4), each a template ``prompts/<name>.j2``."""
QUESTION_TEMPLATES: tuple[str, ...] = typing.get_args(QuestionTemplate)

ReplayMode = Literal["route", "explore"]
"""How the agent moves over a dataset (DESIGN.md section 4): along the recorded routes, or by its own
decisions over the nav graph."""
REPLAY_MODES: tuple[str, ...] = typing.get_args(ReplayMode)

CachePolicy = Literal["read-write", "read-only", "refresh", "off"]
"""Reply-cache policies (see ``VLMConfig.cache_policy``)."""
CACHE_POLICIES: tuple[str, ...] = typing.get_args(CachePolicy)

SuccessRule = Literal["stop", "any-stop"]
"""When a subtask succeeds (``ScoringConfig.success_rule``): ``stop``, the agent stopped (STOP) within the
success distance, as GOAT-Bench and Habitat score; ``any-stop``, the distance where the subtask ended is
within it, STOP or not (a route or step budget that runs out near the goal counts), as MSGNav's public code
scores."""
SUCCESS_RULES: tuple[str, ...] = typing.get_args(SuccessRule)

DEFAULT_PROTOCOL = "default"
"""The protocol profile a run without ``--protocol`` is made under (``configs/default.toml``)."""

DEFAULT_STOP_AFTER = 3
"""VLM requests failing in a row in a way retrying cannot mend that stop a run (``--stop-after-errors``)."""
