"""Hand-built scene graphs for the reasoning tests: real ``SceneGraph`` objects with given image edges E."""

from __future__ import annotations

import numpy as np

from msgnav_replay.graph._m3dsg import SceneGraph
from msgnav_replay.graph._objects import GraphObject


def make_graph(
    categories: dict[int, str], edge_frames: dict[tuple[int, int], set[int]], rooms=None
) -> SceneGraph:
    """A graph with ``categories`` {id: category} (one point each, at x = id) and E = ``edge_frames``
    (H follows through ``add_image_edge``); each object's frame_ids are the frames of its edges."""
    rooms = rooms or {}
    graph = SceneGraph(vocabulary=sorted(set(categories.values())))
    for object_id, category in categories.items():
        point = np.array([[float(object_id), 0.0, 0.0]], dtype=np.float32)
        graph.objects[object_id] = GraphObject(
            object_id, category, point, room=rooms.get(object_id, "living room")
        )
    for (a, b), frames in edge_frames.items():
        for frame_id in sorted(frames):
            graph.add_image_edge(a, b, frame_id)
            for object_id in (a, b):
                if frame_id not in graph.objects[object_id].frame_ids:
                    graph.objects[object_id].frame_ids.append(frame_id)
                    graph.objects[object_id].frame_ids.sort()
    graph.next_object_id = max(categories, default=-1) + 1
    assert graph.check_consistency() == []
    return graph
