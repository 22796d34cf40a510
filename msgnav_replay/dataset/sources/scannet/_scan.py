"""One ScanNet v2 scan folder -> a :class:`SceneSource` for the pipeline.

:func:`open_scan` reads and checks everything but the mesh body and the images (meta, calibration,
every pose, the annotation files' structure), so that bad input fails before anything is written;
:meth:`ScanNetScan.scene_source` then reads the mesh and annotation and hands over:

- the mesh in the y-up world: vertices mapped by Z_UP_TO_Y_UP @ axisAlignment, each triangle's instance
  id from its vertices' (objectId + 1), coloured by its vertex colours;
- one object per annotated instance with vertices: category through the label map (else the raw label),
  room from ``sceneType`` where it names one, box and centre of its vertices in the y-up world; walls,
  floors, ceilings and unnamed 'object's are never goals;
- the recording: the frames with a valid pose (every ``frame_step``-th), poses mapped alike, at the
  output size; instance images from the 2-D ``instance-filt`` export where present (ids unknown to the
  annotation set to 0), else rendered by the pipeline from the annotated mesh.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from zlib import crc32

import numpy as np
import open3d as o3d

from ..._lfs import reject_lfs_pointers
from ...build import (
    ObjectAnnotation,
    RecordedFrame,
    RecordedImages,
    Recording,
    SceneMesh,
    SceneSource,
    SourceError,
    VertexColourShading,
    is_structure,
)
from ._annotation import (
    UNNAMED_CATEGORIES,
    SegmentGroup,
    read_aggregation,
    read_segments,
    triangle_instances,
    vertex_instances,
)
from ._frames import Export, Frame, FrameConverter, InstanceExport, find_export, output_intrinsics
from ._meta import (
    axis_alignment,
    points_to_y_up,
    pose_problem,
    read_key_values,
    room_of_scene_type,
    to_y_up,
)
from ._ply import read_ply

SKIPPED_BY_STEP = "left out by the frame step"


@dataclass(frozen=True)
class ScanFiles:
    """The files of a scan folder, named after its scan id."""

    folder: Path
    scan_id: str

    @property
    def meta(self) -> Path:
        return self.folder / f"{self.scan_id}.txt"

    @property
    def mesh(self) -> Path:
        return self.folder / f"{self.scan_id}_vh_clean_2.ply"

    @property
    def segments(self) -> Path:
        return self.folder / f"{self.scan_id}_vh_clean_2.0.010000.segs.json"

    @property
    def aggregation(self) -> Path:
        return self.folder / f"{self.scan_id}.aggregation.json"

    @property
    def sens(self) -> Path:
        return self.folder / f"{self.scan_id}.sens"


def scan_id_of(folder: Path) -> str | None:
    """The scan id of a folder holding ``<id>_vh_clean_2.ply`` (the folder's name when it matches)."""
    if (folder / f"{folder.name}_vh_clean_2.ply").is_file():
        return folder.name
    meshes = sorted(folder.glob("*_vh_clean_2.ply"))
    return meshes[0].name.removesuffix("_vh_clean_2.ply") if len(meshes) == 1 else None


@dataclass(frozen=True)
class ScanNetScan:
    """A checked scan: its files, meta facts, recorded frames and the valid frames' poses (y-up world)."""

    files: ScanFiles
    alignment: np.ndarray
    """axisAlignment (identity when absent)."""
    room: str | None
    export: Export
    frames: tuple[Frame, ...]
    """Frames to import, in recorded order."""
    poses: tuple[np.ndarray, ...]
    """Their camera-to-world poses in the y-up world."""
    colour_size: tuple[int, int]
    depth_size: tuple[int, int]
    instance_export: InstanceExport
    skipped: dict[str, int]
    notes: tuple[str, ...]

    @property
    def scan_id(self) -> str:
        return self.files.scan_id

    def scene_source(
        self, out_size: tuple[int, int], label_map: dict[str, str] | None, station_window: float
    ) -> SceneSource:
        """Read the mesh and annotation; the scene as the pipeline takes it."""
        ply = read_ply(self.files.mesh)
        if ply.colours is None:
            raise SourceError(self.files.mesh, "vertex element lacks red, green, blue (no vertex colours)")
        segments = read_segments(self.files.segments, len(ply.vertices))
        groups = read_aggregation(self.files.aggregation)
        vertex_instance = vertex_instances(segments, groups)
        vertices = points_to_y_up(ply.vertices, self.alignment)
        objects, notes = _objects(groups, vertex_instance, vertices, self.room, label_map)
        if not objects:
            raise SourceError(self.files.aggregation, "no annotated object covers any vertex of the mesh")
        known = np.zeros(max(o.instance_id for o in objects) + 1, dtype=bool)
        known[[o.instance_id for o in objects]] = True
        mesh = _mesh(vertices, ply.faces, ply.colours, vertex_instance)
        if seen_from_behind(mesh, self.poses):
            mesh = _mesh(vertices, ply.faces[:, [0, 2, 1]], ply.colours, vertex_instance)
            notes.append("the mesh was wound inside out (its cameras saw the back of its faces): turned")
        return SceneSource(
            scene_id=self.scan_id,
            mesh=mesh,
            objects=tuple(objects),
            stream=crc32(self.scan_id.encode()),
            recording=self._recording(out_size, known, station_window),
            room_of=lambda x, z: self.room,
            notes=self.notes + tuple(notes),
            skipped_frames=self.skipped,
        )

    def _recording(self, out_size: tuple[int, int], known: np.ndarray, station_window: float) -> Recording:
        converter = FrameConverter(self.export, self.colour_size, self.depth_size, out_size)
        fx, fy, cx, cy = output_intrinsics(self.export.depth, self.depth_size, out_size)
        by_index = dict(zip((f.index for f in self.frames), self.frames, strict=True))
        recorded = tuple(
            RecordedFrame(frame.index, float(frame.index), pose, fx, fy, cx, cy)
            for frame, pose in zip(self.frames, self.poses, strict=True)
        )

        def load(frame: RecordedFrame) -> RecordedImages:
            instances = self.instance_export.read(frame.frame_id)
            if instances is not None:
                instances = np.where(instances < len(known), instances, 0)
                instances = np.where(known[instances], instances, 0)
            return converter.convert(by_index[frame.frame_id], instances)

        return Recording(
            frames=recorded,
            width=out_size[0],
            height=out_size[1],
            depth_scale=self.export.depth_shift,
            load=load,
            station_window=station_window,
        )


def _mesh(
    vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray, vertex_instance: np.ndarray
) -> SceneMesh:
    """The scan's mesh with its triangles' instance ids and vertex colours."""
    return SceneMesh.build(
        vertices,
        faces,
        triangle_instances(vertex_instance, faces),
        VertexColourShading(colours, faces.astype(np.uint32)),
    )


def seen_from_behind(mesh: SceneMesh, poses: tuple[np.ndarray, ...], samples: int = 40) -> bool:
    """True when the recorded cameras mostly see the back of the surfaces they look at (the mesh is wound
    inside out): rays along a 5 x 5 fan of directions ((-0.4..0.4), (-0.3..0.3), 1) from up to ``samples``
    cameras spread over the recording hit triangles whose normal n points away, n . d > 0, more often than
    not. Viewpoint visibility trusts the normals' side."""
    fan = np.stack(np.meshgrid(np.linspace(-0.4, 0.4, 5), np.linspace(-0.3, 0.3, 5)), axis=-1).reshape(-1, 2)
    local = np.concatenate([fan, np.ones((len(fan), 1))], axis=1)
    chosen = np.unique(np.linspace(0, len(poses) - 1, min(samples, len(poses))).astype(int))
    rays = np.concatenate(
        [
            np.concatenate([np.tile(poses[i][:3, 3], (len(local), 1)), local @ poses[i][:3, :3].T], axis=1)
            for i in chosen
        ]
    ).astype(np.float32)
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor(rays))
    hit = np.isfinite(hits["t_hit"].numpy())
    facing = np.einsum("ij,ij->i", hits["primitive_normals"].numpy()[hit], rays[hit, 3:])
    return bool(hit.any() and (facing > 0).mean() > 0.5)


def _objects(
    groups: list[SegmentGroup],
    vertex_instance: np.ndarray,
    vertices: np.ndarray,
    room: str | None,
    label_map: dict[str, str] | None,
) -> tuple[list[ObjectAnnotation], list[str]]:
    """The annotated objects with at least one vertex, and notes on labels and empty objects."""
    objects, unmapped, empty = [], set(), []
    for group in sorted(groups, key=lambda g: g.object_id):
        points = vertices[vertex_instance == group.object_id + 1]
        if len(points) == 0:
            empty.append(group.object_id)
            continue
        category = group.label or "object"
        if label_map is not None:
            if category not in label_map:
                unmapped.add(category)
            category = label_map.get(category, category)
        objects.append(
            ObjectAnnotation(
                instance_id=group.object_id + 1,
                category=category,
                room=room,
                bbox_min=points.min(axis=0),
                bbox_max=points.max(axis=0),
                targetable=not is_structure(category) and category not in UNNAMED_CATEGORIES,
            )
        )
    notes = []
    if unmapped:
        listed = ", ".join(sorted(unmapped)[:8]) + (" ..." if len(unmapped) > 8 else "")
        notes.append(f"{len(unmapped)} label(s) not in the label map kept as annotated: {listed}")
    if empty:
        notes.append(
            f"{len(empty)} annotated object(s) cover no vertex and were left out: objectId {empty[:8]}"
        )
    return objects, notes


def open_scan(folder: Path, *, frame_step: int = 1) -> ScanNetScan:
    """Read and check a scan folder's meta, calibration, frame listing and poses (not the images nor the
    mesh body); a :class:`SourceError` naming the file for anything missing or malformed."""
    scan_id = scan_id_of(folder)
    if scan_id is None:
        raise SourceError(folder, "not a ScanNet scan folder (no <scan id>_vh_clean_2.ply)")
    files = ScanFiles(folder, scan_id)
    for required in (files.segments, files.aggregation):
        if not required.is_file():
            raise SourceError(required, "missing (the scan's object annotation)")
    reject_lfs_pointers((files.mesh, files.segments, files.aggregation))
    notes = []
    if files.meta.is_file():
        meta = read_key_values(files.meta)
        alignment = axis_alignment(meta, files.meta)
        if "axisAlignment" not in meta:
            notes.append("no axisAlignment in the meta file: the scan is used unaligned (as test scans are)")
        room = room_of_scene_type(meta.get("sceneType"))
    else:
        notes.append(f"no meta file {files.meta.name}: no axis alignment, no room")
        alignment, room = np.eye(4), None
    export = find_export(folder, scan_id)
    if export.layout != ".sens" and files.sens.is_file():
        notes.append(f"frames from the {export.layout} export, not from {files.sens.name}")
    instance_export = InstanceExport(folder, scan_id)
    if not instance_export.available:
        notes.append(
            "no 2-D instance export (instance-filt/, _2d-instance-filt.zip): instances from the mesh"
        )
    skipped: Counter[str] = Counter()
    frames, poses = [], []
    for frame in export.frames:
        if frame.index % frame_step:
            skipped[SKIPPED_BY_STEP] += 1
            continue
        pose = frame.read_pose()
        problem = pose_problem(pose)
        if problem is not None:
            skipped[problem] += 1
            continue
        frames.append(frame)
        poses.append(to_y_up(pose, alignment))
    if not frames:
        raise SourceError(export.source, "no frame has a valid pose")
    colour, depth = frames[0].read_colour(), frames[0].read_depth()
    return ScanNetScan(
        files=files,
        alignment=alignment,
        room=room,
        export=export,
        frames=tuple(frames),
        poses=tuple(poses),
        colour_size=(colour.shape[1], colour.shape[0]),
        depth_size=(depth.shape[1], depth.shape[0]),
        instance_export=instance_export,
        skipped=dict(skipped),
        notes=tuple(notes),
    )
