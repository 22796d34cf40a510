"""What a perception plugin returns for one frame (paper 3.2, Object Update: the frame-level object set)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One detected object instance in one frame. Carries no global instance id: association is the graph's
    job."""

    mask: np.ndarray
    """bool [H, W] at the frame's resolution."""
    category: str
    """A category of the vocabulary the plugin was given."""
    confidence: float
    """Detector score in [0, 1]."""
    feature: np.ndarray | None = None
    """float32 [D] visual embedding (e.g. CLIP), L2-normalised; None when the plugin has none."""
    room: str | None = None
    """Room label, when the plugin knows it."""
