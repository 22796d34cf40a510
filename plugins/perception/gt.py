"""Ground-truth perception that behaves like an open-vocabulary detector (paper 3.2, Object Update).

Masks come from the dataset's instance images and categories from
``objects.parquet``, but the plugin reports only categories of the current
vocabulary (so the Adaptive Vocabulary Update has something to do). A label
outside the initial vocabulary (one AVU added, e.g. "fish tank") also names
the instances whose category it means (:func:`label_meanings`), as a detector
prompted with that text would find them; the detection carries the label. It hands
over no instance ids (association is the graph's job), drops masks smaller
than ``min_mask_pixels`` and hands over the dataset's room of an instance
only when ``perception.rooms`` is ``ground-truth`` (analysis; the default for
an oracle alone). It can add seeded noise to measure robustness:
missed detections, label confusion between similar categories, mask
erosion/dilation, multiplicative depth noise and a random-walk pose drift.
Every random draw is seeded by (seed, frame id[, instance id]), so a frame
detected again (AVU re-detection) sees the same noise.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Sequence
from typing import Annotated

import numpy as np
from annotated_types import Ge, Le

from msgnav_replay.config import Fraction, NonNegative, PerceptionConfig, config_section
from msgnav_replay.dataset import Frame, Scene
from msgnav_replay.perception import Detection, initial_vocabulary

_MISS_STREAM, _CONFUSION_STREAM, _DEPTH_STREAM, _DRIFT_STREAM = 0, 1, 2, 3


def similar_categories(category: str, candidates: Sequence[str]) -> list[str]:
    """Candidates sharing a word with ``category`` ("office chair" ~ "chair"; "armchair" shares none),
    sorted."""
    words = set(category.split())
    return sorted(other for other in set(candidates) if other != category and words & set(other.split()))


def label_meanings(
    labels: Sequence[str], categories: Sequence[str], similarity: np.ndarray, threshold: float
) -> dict[str, str]:
    """{category: the label that names it}: for each category, the label of highest cosine
    ``similarity[label, category]`` when it is at least ``threshold`` (ties to the first label)."""
    meanings = {}
    for column, category in enumerate(categories):
        if len(labels) == 0:
            break
        best = int(np.argmax(similarity[:, column]))
        if similarity[best, column] >= threshold:
            meanings[category] = labels[best]
    return meanings


@config_section
class GroundTruthConfig(PerceptionConfig):
    """The perception section of the gt plugin: the core keys and the plugin's seeded noise."""

    miss_rate: Fraction = 0.0
    """Probability that a visible instance is not detected in a frame."""
    confusion_rate: Fraction = 0.0
    """Probability that a detection gets a similar category's label."""
    mask_morphology_px: Annotated[int, Ge(-32), Le(32)] = 0
    """Erode (negative) or dilate (positive) masks by this many pixels (at most 32 either way: a mask grown
    or shrunk further no longer resembles a detector's)."""
    depth_noise_std: NonNegative = 0.0
    """Std of multiplicative depth noise (fraction of depth)."""
    pose_drift_std: NonNegative = 0.0
    """Std of the per-frame translation drift added to poses (m)."""
    label_similarity: Annotated[float, Ge(-1), Le(1)] | None = 0.65
    """A label the Adaptive Vocabulary Update added (outside ScanNet-200) also names the instances whose
    category it means, as an open-vocabulary detector would ("fish tank" finds the aquarium): sentence-
    embedding cosine >= this (all-MiniLM-L6-v2: "fish tank"/"aquarium" 0.82, "bird cage"/"birdcage" 0.67,
    while no ScanNet-200 name comes above 0.50 to any of the generator's novel categories). None: exact
    names only."""


class GroundTruthPerception:
    """Detections from ground-truth instance masks, restricted to the vocabulary, with optional seeded
    noise."""

    name = "gt"
    config_class = GroundTruthConfig

    def __init__(self, config: GroundTruthConfig, scene: Scene):
        self.config = config
        self.categories = {instance_id: record.category for instance_id, record in scene.objects.items()}
        self.rooms = (
            {instance_id: record.room for instance_id, record in scene.objects.items()}
            if config.rooms == "ground-truth"
            else {}
        )
        """The dataset's room of each instance, only when ``config.rooms`` says ground-truth."""
        self.scene_categories = sorted(set(self.categories.values()))
        self.warnings: Counter[str] = Counter()
        """Skipped inputs by reason (frames without instance image, unknown instance ids)."""
        self._plain_names = frozenset(initial_vocabulary()) | frozenset(self.scene_categories)
        """Names that are never matched by meaning: the initial vocabulary's and the scene's categories."""
        self._meanings: dict[tuple[tuple[str, ...], tuple[str, ...]], dict[str, str]] = {}
        self._drift: dict[int, np.ndarray] = {}
        self._drift_total = np.zeros(3)

    def observe(self, frame: Frame) -> Frame:
        """The frame with depth noise (z * (1 + N(0, depth_noise_std))) and pose drift (random walk of
        translation)."""
        config = self.config
        if config.depth_noise_std <= 0 and config.pose_drift_std <= 0:
            return frame
        depth, record = frame.depth, frame.record
        if config.depth_noise_std > 0 and depth is not None:
            rng = np.random.default_rng([config.seed, _DEPTH_STREAM, frame.frame_id])
            noise = rng.normal(0.0, config.depth_noise_std, size=depth.shape).astype(np.float32)
            depth = depth * (1.0 + noise)
        if config.pose_drift_std > 0:
            pose = record.pose.copy()
            pose[:3, 3] += self._drift_of(frame.frame_id)
            record = dataclasses.replace(record, pose=pose)
        return dataclasses.replace(frame, depth=depth, record=record)

    def _drift_of(self, frame_id: int) -> np.ndarray:
        """Accumulated drift at a frame: the sum of N(0, std) steps over frames in order of first
        observation."""
        if frame_id not in self._drift:
            rng = np.random.default_rng([self.config.seed, _DRIFT_STREAM, frame_id])
            self._drift_total = self._drift_total + rng.normal(0.0, self.config.pose_drift_std, size=3)
            self._drift[frame_id] = self._drift_total
        return self._drift[frame_id]

    def detect(self, frame: Frame, vocabulary: Sequence[str]) -> list[Detection]:
        """One detection per visible instance of a vocabulary category with at least ``min_mask_pixels``
        pixels."""
        if frame.instances is None:
            self.warnings["frame without instance image"] += 1
            return []
        config = self.config
        allowed = set(vocabulary)
        named_by = self.named_by(allowed)
        pixel_counts = instance_pixel_counts(frame.instances)
        detections = []
        for instance_id in np.flatnonzero(pixel_counts[1:] >= config.min_mask_pixels) + 1:
            instance_id = int(instance_id)
            category = self.categories.get(instance_id)
            if category is None:
                self.warnings["instance id not in objects.parquet"] += 1
                continue
            if category not in allowed:
                if category not in named_by:
                    continue
                category = named_by[category]
            if config.miss_rate > 0:
                miss_rng = np.random.default_rng([config.seed, _MISS_STREAM, frame.frame_id, instance_id])
                if miss_rng.random() < config.miss_rate:
                    continue
            mask = frame.instances == instance_id
            if config.mask_morphology_px != 0:
                mask = _morph(mask, config.mask_morphology_px)
                if mask.sum() < config.min_mask_pixels:
                    continue
            if config.confusion_rate > 0:
                category = self._confuse(category, allowed, frame.frame_id, instance_id)
            detections.append(
                Detection(mask=mask, category=category, confidence=1.0, room=self.rooms.get(instance_id))
            )
        return detections

    def named_by(self, vocabulary: set[str]) -> dict[str, str]:
        """{scene category outside ``vocabulary``: the added label that means it} (:func:`label_meanings`
        over the labels that are neither initial-vocabulary names nor scene categories)."""
        threshold = self.config.label_similarity
        labels = tuple(sorted(vocabulary - self._plain_names))
        if threshold is None or not labels:
            return {}
        unnamed = tuple(c for c in self.scene_categories if c not in vocabulary)
        if (labels, unnamed) not in self._meanings:
            from msgnav_plugins._text_embedding import embed

            similarity = embed(labels) @ embed(unnamed).T if unnamed else np.zeros((len(labels), 0))
            self._meanings[labels, unnamed] = label_meanings(labels, unnamed, similarity, threshold)
        return self._meanings[labels, unnamed]

    def _confuse(self, category: str, allowed: set[str], frame_id: int, instance_id: int) -> str:
        """With probability ``confusion_rate``, a similar vocabulary category (shared word, else another of
        the scene's)."""
        rng = np.random.default_rng([self.config.seed, _CONFUSION_STREAM, frame_id, instance_id])
        if rng.random() >= self.config.confusion_rate:
            return category
        options = similar_categories(category, allowed) or [
            c for c in self.scene_categories if c in allowed and c != category
        ]
        return options[rng.integers(len(options))] if options else category


def instance_pixel_counts(instances: np.ndarray) -> np.ndarray:
    """int64 [max id + 1]: pixels of each instance id, ``np.bincount`` of the image; a uint8 or uint16 image
    (every dataset's) is counted by OpenCV's histogram, which reads it without first widening it to int64
    (a third of the time at 640x480; exact below 2^24 pixels, float32's integers)."""
    if instances.dtype not in (np.uint8, np.uint16) or instances.size >= 2**24 or instances.ndim != 2:
        return np.bincount(instances.ravel())
    import cv2  # here: the configuration loads this module, and a command's first checks decode nothing

    top = int(instances.max()) + 1
    counts = cv2.calcHist([np.ascontiguousarray(instances)], [0], None, [top], [0, top])
    return counts.ravel().astype(np.int64)


def _morph(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Dilate (pixels > 0) or erode (pixels < 0) with a (2|pixels|+1)-square kernel."""
    import cv2  # here: the configuration loads this module, and a command's first checks decode nothing

    kernel = np.ones((2 * abs(pixels) + 1,) * 2, dtype=np.uint8)
    operation = cv2.dilate if pixels > 0 else cv2.erode
    return operation(mask.astype(np.uint8), kernel).astype(bool)
