"""Replaying recorded frames into a scene graph: which frames a route shows, in order, and the loop over
them."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from ..dataset import Episode, Frame, FrameRecord, Scene
from ._builder import GraphBuilder


def route_stations(episode: Episode) -> list[int]:
    """The episode's start station then every subtask's recorded route, consecutive repeats removed."""
    stations = [episode.start_station]
    for subtask in episode.subtasks:
        for station in subtask.route or ():
            if station != stations[-1]:
                stations.append(station)
    return stations


def replay_records(scene: Scene, episode: Episode | None = None) -> list[FrameRecord]:
    """Frames observed along an episode's routes (each station's views in frame-id order, every time it is
    visited), or every frame of the scene in frame-id order when ``episode`` is None."""
    if episode is None:
        return [scene.frames[frame_id] for frame_id in sorted(scene.frames)]
    return [
        record for station in route_stations(episode) for record in scene.frames_by_station.get(station, [])
    ]


def build_over(
    builder: GraphBuilder, frames: Iterable[Frame], on_frame: Callable[[Frame], None] | None = None
) -> GraphBuilder:
    """Feed frames to ``builder.add_frame`` in order (``on_frame`` sees each frame first); returns the
    builder."""
    for frame in frames:
        if on_frame is not None:
            on_frame(frame)
        builder.add_frame(frame)
    return builder


def camera_positions(records: Iterable[FrameRecord]) -> np.ndarray:
    """Camera centres (pose translation) of frames, float64 [N, 3]."""
    positions = [record.pose[:3, 3] for record in records]
    return np.array(positions, dtype=np.float64).reshape(-1, 3)
