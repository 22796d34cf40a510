"""One scene -> dataset pipeline for every source (synthetic apartments, ScanNet scans, HM3D meshes).

A source reads or makes a scene and hands it over as a :class:`SceneSource`:

- ``mesh`` (:class:`SceneMesh`): the scene's triangles in the format's **y-up world** (metres), the
  **instance id of every triangle** (0 = structure or unannotated) and a **colour model**
  (:class:`Shading`: ``shade(RayHits)`` gets the hit triangle ids, their **barycentric coordinates** and
  the ray geometry, and returns RGB): per-vertex colours (:class:`VertexColourShading`, a ScanNet scan),
  a texture sampled at UVs interpolated with the barycentric coordinates (an HM3D ``.glb``), or a
  procedural one (the synthetic apartments);
- ``objects`` (:class:`ObjectAnnotation`): per instance its category, room (or None), axis-aligned box
  and centre in the y-up world, and whether it may be a goal (not walls and floors);
- optionally a ``recording`` (:class:`Recording`): frames with camera-to-world poses (OpenCV axes, y-up
  world), intrinsics at the output size and a loader of their RGB, depth and (optional) instance images;
- optionally its own nav map or station candidates, the room at a floor position, its novel categories,
  and notes for the summary (missing optional files, frames skipped and why);
- optionally its own episodes (:class:`GivenEpisode`: GOAT-Bench's start poses and subtasks with targets,
  viewpoints, text and image-goal cameras), which replace the planned ones.

The stages, one copy each, in the order :func:`build_dataset` runs them per scene:

1. nav map (``_navmap``): from the mesh (floor-height cells with the agent's radius and height
   clearance; no navmesh), unless the source gives one;
2. stations (``_stations``): grouped from the recorded trajectory and linked along it, or placed on the
   navigable floor (a grid, or the source's candidates; plus a station at each given episode's start);
   linked where the floor between is free;
3. frames (``_frames``): recorded frames converted, or views rendered at the stations by CPU ray casting
   (``_render``, open3d ``RaycastingScene``: depth, instance ids and the shading's colour from the same
   rays); instance images a recording lacks are rendered from the mesh;
4. goal viewpoints (``_viewpoints``) by visibility against the mesh;
5. episodes (``_episodes``): object, description and image goals planned from the annotations,
   lifelong, with routes (along the recording when there is one), or the source's own episodes routed
   over the nav graph; image goals cropped from the best recorded frame or rendered (``_goals``);
   viewpoints a fraction of a cell off the nav map snapped;
6. the writer (``_writer``): deterministic files in a staging folder moved into place at the end, and a
   :class:`BuildSummary`.

The importers build through ``_units`` (:func:`build_units`): each scan or HM3D scene a unit, converted
in a process of its own when there are several workers, recorded as done in the dataset's ``.build/`` so
that a build run again keeps what it converted before.
"""

from typing import TYPE_CHECKING

from ._config import BuildConfig, BuildError

if TYPE_CHECKING:
    from ._mesh import RayHits, SceneMesh, Shading, VertexColourShading, sample_surface, triangle_normals
    from ._navmap import navigable_floor, navmap_from_mesh, segment_clear, snap_to_navmap
    from ._pipeline import BuildSummary, SceneSummary, build_dataset
    from ._render import Camera, View, intrinsics_from_hfov, look_pose, render
    from ._source import (
        GivenEpisode,
        GivenSubtask,
        ObjectAnnotation,
        RecordedFrame,
        RecordedImages,
        Recording,
        SceneSource,
        SourceError,
        is_structure,
    )
    from ._stations import StationGraph
    from ._units import BuildUnit, FrameEvents, UnitResult, build_units

__all__ = [
    "BuildConfig",
    "RayHits",
    "SceneMesh",
    "Shading",
    "VertexColourShading",
    "sample_surface",
    "triangle_normals",
    "navigable_floor",
    "navmap_from_mesh",
    "segment_clear",
    "snap_to_navmap",
    "BuildSummary",
    "SceneSummary",
    "build_dataset",
    "Camera",
    "View",
    "intrinsics_from_hfov",
    "look_pose",
    "render",
    "BuildError",
    "GivenEpisode",
    "GivenSubtask",
    "ObjectAnnotation",
    "RecordedFrame",
    "RecordedImages",
    "Recording",
    "SceneSource",
    "SourceError",
    "is_structure",
    "StationGraph",
    "BuildUnit",
    "FrameEvents",
    "UnitResult",
    "build_units",
]

_LAZY = {
    "RayHits": "_mesh",
    "SceneMesh": "_mesh",
    "Shading": "_mesh",
    "VertexColourShading": "_mesh",
    "sample_surface": "_mesh",
    "triangle_normals": "_mesh",
    "navigable_floor": "_navmap",
    "navmap_from_mesh": "_navmap",
    "segment_clear": "_navmap",
    "snap_to_navmap": "_navmap",
    "BuildSummary": "_pipeline",
    "SceneSummary": "_pipeline",
    "build_dataset": "_pipeline",
    "Camera": "_render",
    "View": "_render",
    "intrinsics_from_hfov": "_render",
    "look_pose": "_render",
    "render": "_render",
    "GivenEpisode": "_source",
    "GivenSubtask": "_source",
    "ObjectAnnotation": "_source",
    "RecordedFrame": "_source",
    "RecordedImages": "_source",
    "Recording": "_source",
    "SceneSource": "_source",
    "SourceError": "_source",
    "is_structure": "_source",
    "StationGraph": "_stations",
    "BuildUnit": "_units",
    "FrameEvents": "_units",
    "UnitResult": "_units",
    "build_units": "_units",
}
"""Public name -> the module defining it, imported on first use."""


def __getattr__(name: str):
    """The pipeline itself (open3d and all) is imported on first use, so that reading BuildConfig's
    defaults (e.g. for the command line's help) stays cheap."""
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
