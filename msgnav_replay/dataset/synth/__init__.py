"""Procedural benchmark generator: multi-room apartments rendered by CPU ray casting into format v1.

``synthesize(out_dir, SynthConfig(...))`` writes a complete dataset (DESIGN.md
section 3): stations with 7 views each (RGB, depth, instance ids), the nav
map, ground-truth objects, and GOAT-style lifelong episodes with goal
viewpoints and recorded routes.
"""

from ._config import SynthConfig
from ._synthesize import SceneSummary, synthesize

__all__ = ["SceneSummary", "SynthConfig", "synthesize"]
