"""Settings of the synthetic benchmark generator (every default in one place)."""

from __future__ import annotations

from dataclasses import dataclass

NOVEL_CATEGORIES: tuple[str, ...] = (
    "air purifier",
    "aquarium",
    "birdcage",
    "globe",
    "humidifier",
    "rocking horse",
    "telescope",
    "vase",
)
"""Household categories the generator can place that are not in ScanNet-200 (MSGNav's initial vocabulary,
paper 3.3.2) and share no word with any of its categories: goals of these categories can only be found after
the Adaptive Vocabulary Update adds them, as GOAT-Bench's novel goal categories require."""


@dataclass(frozen=True)
class SynthConfig:
    """What ``synthesize`` makes: how many scenes and episodes, and how they are recorded."""

    scenes: int = 3
    """Number of apartments (scene ids s0, s1, ...)."""
    episodes_per_scene: int = 4
    """Lifelong episodes per scene."""
    seed: int = 0
    """Seed of everything random; the same seed gives byte-identical files."""
    width: int = 256
    height: int = 256
    """Image size of the recorded views (px)."""
    name: str = "msgnav-synth"
    """Dataset name written to dataset.json."""
    hfov_deg: float = 120.0
    """Horizontal field of view of the recorded views (MSGNav: 120)."""
    pitch_deg: float = -30.0
    """Camera pitch, negative looks down (MSGNav: -30)."""
    views_per_station: int = 7
    view_step_deg: float = 40.0
    """MSGNav takes 7 views 40 degrees apart in yaw at every station."""
    camera_height: float = 1.5
    """Camera height above the floor (m)."""
    station_spacing: float = 1.0
    """Target distance between neighbouring stations on the free floor (m)."""
    nav_resolution: float = 0.05
    """Nav-map cell size (m)."""
    agent_radius: float = 0.18
    """Obstacles are dilated by this radius on the nav map (m)."""
    max_depth: float = 10.0
    """Depth beyond this is stored as 0 (no depth) (m)."""
    jpeg_quality: int = 88
    """JPEG quality of RGB views and image goals."""
    goal_hfov_deg: float = 90.0
    """Field of view of image-goal pictures."""
    subtasks_min: int = 3
    subtasks_max: int = 5
    """Subtasks per episode, drawn uniformly in [min, max] (GOAT-Bench's episodes have 5-10: 2669 subtasks
    in 360 episodes; the sample keeps 3-5 so that its evaluation stays about a minute)."""
    success_distance: float = 0.25
    """GOAT-like success threshold written to dataset.json (m)."""
    viewpoint_radius: float = 1.0
    """Goal viewpoints lie within this distance of the object's footprint (m)."""
    viewpoint_step: float = 0.1
    """Spacing of the candidate viewpoint positions (m)."""
    visible_fraction: float = 0.55
    """A viewpoint sees the object well if this fraction of its camera-facing samples is unoccluded."""
    surface_samples: int = 96
    """Surface points sampled per object for the viewpoint visibility test."""
    station_sight_fraction: float = 0.002
    """A station sees an object well if it covers this fraction of the pixels of one of its views."""
    novel_categories: tuple[str, ...] = NOVEL_CATEGORIES
    """Categories outside ScanNet-200 that may be placed (a subset of ``NOVEL_CATEGORIES``; () for none).
    They exist to exercise open-vocabulary detection and the Adaptive Vocabulary Update."""
    novel_probability: float = 0.6
    """Chance that each place for a novel object in a scene (e.g. a globe on the bedroom desk) is filled."""
    novel_goal_fraction: float = 0.15
    """Chance that a subtask targets a novel-category object (when the scene has one not yet targeted in the
    episode); the other subtasks target ScanNet-200 objects."""

    def __post_init__(self) -> None:
        checks = {
            "scenes >= 1": self.scenes >= 1,
            "episodes_per_scene >= 1": self.episodes_per_scene >= 1,
            "width >= 16": self.width >= 16,
            "height >= 16": self.height >= 16,
            "10 <= hfov_deg < 170": 10.0 <= self.hfov_deg < 170.0,
            "views_per_station >= 1": self.views_per_station >= 1,
            "station_spacing >= 0.5": self.station_spacing >= 0.5,
            "1 <= subtasks_min <= subtasks_max": 1 <= self.subtasks_min <= self.subtasks_max,
            "1 <= jpeg_quality <= 100": 1 <= self.jpeg_quality <= 100,
            "novel_categories within NOVEL_CATEGORIES": set(self.novel_categories) <= set(NOVEL_CATEGORIES),
            "0 <= novel_probability <= 1": 0.0 <= self.novel_probability <= 1.0,
            "0 <= novel_goal_fraction <= 1": 0.0 <= self.novel_goal_fraction <= 1.0,
        }
        bad = [rule for rule, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid synth setting(s), each must hold: {'; '.join(bad)}")
