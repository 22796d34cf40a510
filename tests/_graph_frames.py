"""Hand-made frames and a scripted perception plugin for the perception and graph tests."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from msgnav_replay.dataset import Frame, FrameRecord
from msgnav_replay.perception import Detection

SIZE = 64
FOCAL = 100.0
CENTER = 32.0


def make_frame(
    frame_id: int,
    depth: np.ndarray | None,
    *,
    pose: np.ndarray | None = None,
    instances: np.ndarray | None = None,
) -> Frame:
    """A 64x64 frame, fx = fy = 100, cx = cy = 32, identity pose unless given; image paths are never read."""
    record = FrameRecord(
        frame_id=frame_id,
        station_id=0,
        rgb=f"rgb/{frame_id}.png",
        depth=f"depth/{frame_id}.png",
        instances=None,
        pose=np.eye(4) if pose is None else pose,
        fx=FOCAL,
        fy=FOCAL,
        cx=CENTER,
        cy=CENTER,
        width=SIZE,
        height=SIZE,
        depth_scale=1000.0,
    )
    return Frame(record=record, rgb=np.zeros((SIZE, SIZE, 3), np.uint8), depth=depth, instances=instances)


def box_mask(rows: tuple[int, int], cols: tuple[int, int], size: int = SIZE) -> np.ndarray:
    """bool mask with rows[0]..rows[1] and cols[0]..cols[1] (inclusive) set."""
    mask = np.zeros((size, size), dtype=bool)
    mask[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1] = True
    return mask


class ScriptedPerception:
    """Returns the detections scripted for each frame id, restricted to the vocabulary like a real
    detector."""

    name = "scripted"

    def __init__(self, script: dict[int, list[Detection]]):
        self.script = script
        self.calls: list[tuple[int, tuple[str, ...]]] = []

    def detect(self, frame: Frame, vocabulary: Sequence[str]) -> list[Detection]:
        self.calls.append((frame.frame_id, tuple(vocabulary)))
        allowed = set(vocabulary)
        return [d for d in self.script.get(frame.frame_id, []) if d.category in allowed]


def detection(mask: np.ndarray, category: str, feature: np.ndarray | None = None) -> Detection:
    return Detection(mask=mask, category=category, confidence=1.0, feature=feature, room="kitchen")
