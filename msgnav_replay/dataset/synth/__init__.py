"""Procedural benchmark generator: multi-room apartments rendered by CPU ray casting into format v1.

``synthesize(out_dir, SynthConfig(...))`` writes a complete dataset (DESIGN.md
section 3): stations with 7 views each (RGB, depth, instance ids), the nav
map, ground-truth objects, and GOAT-style lifelong episodes with goal
viewpoints and recorded routes.
"""

from typing import TYPE_CHECKING

from ._config import SynthConfig

if TYPE_CHECKING:
    from ._synthesize import SceneSummary, synthesize

__all__ = ["SceneSummary", "SynthConfig", "synthesize"]


def __getattr__(name: str):
    """The generator itself (open3d and all) is imported on first use, so that reading SynthConfig's
    defaults (e.g. for the command line's help) stays cheap."""
    if name in ("SceneSummary", "synthesize"):
        from . import _synthesize

        return getattr(_synthesize, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
