"""Finding an HM3D scene's files from an episode's ``scene_id``, and the .basis.glb -> .glb fallback.

Episodes name ``hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb`` relative to ``data/scene_datasets``
(a leading ``data/scene_datasets/`` is stripped; real files contain ``hm3d/val//...``). Beside it HM3D
ships ``<hash>.semantic.glb`` and ``<hash>.semantic.txt``, and its glb download the plain ``<hash>.glb``,
whose ordinary image textures can be decoded here, unlike the Basis Universal ones of the ``.basis.glb``
(shared/formats/goat_hm3d.md, sections 1 and 5).
"""

from __future__ import annotations

import posixpath
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..._lfs import lfs_pointer_size, reject_lfs_pointer, reject_lfs_pointers
from ..._types import DatasetError

if TYPE_CHECKING:
    from ._gltf import TexturedMesh

SCENE_PATH_PREFIX = "data/scene_datasets/"
"""habitat-lab's ``DEFAULT_SCENE_PATH_PREFIX``, stripped from scene ids."""
_SEARCH_DEPTH = 3
"""Folder levels below the scenes root searched for a scene folder the scene id does not lead to."""


@dataclass(frozen=True)
class HM3DSceneFiles:
    """The files of one HM3D scene."""

    scene_hash: str
    """e.g. ``TEEsavR23oF``."""
    render_glbs: tuple[Path, ...]
    """Render meshes in the order tried: the plain ``<hash>.glb``, then ``<hash>.basis.glb``."""
    semantic_glb: Path | None
    semantic_txt: Path | None

    def reject_lfs_pointers(self) -> None:
        """An ``LFSPointerError`` for the first file the import would read that is a Git LFS pointer: the
        render mesh when every one there is a pointer, the semantic mesh, semantic.txt."""
        if all(lfs_pointer_size(path) is not None for path in self.render_glbs):
            reject_lfs_pointer(self.render_glbs[0])
        for path in (self.semantic_glb, self.semantic_txt):
            if path is not None:
                reject_lfs_pointer(path)


def normalise_scene_id(scene_id: str) -> str:
    """``scene_id`` with repeated slashes collapsed, ``.`` segments removed and a leading
    ``data/scene_datasets/`` stripped: ``hm3d/val//00800-X/X.basis.glb`` -> ``hm3d/val/00800-X/X.basis.glb``.
    """
    normalised = posixpath.normpath(scene_id.replace("\\", "/"))
    if normalised.startswith(SCENE_PATH_PREFIX):
        normalised = normalised[len(SCENE_PATH_PREFIX) :]
    return normalised


def scene_hash(scene_id: str) -> str:
    """The scene's hash: its file name up to the first dot (``TEEsavR23oF.basis.glb`` -> ``TEEsavR23oF``)."""
    return posixpath.basename(normalise_scene_id(scene_id)).split(".")[0]


def _candidate_folders(scenes_root: Path, scene_id: str) -> list[Path]:
    """Where the scene's folder may be: the scene id's folder below the root, or below the root with its
    leading components dropped (a root that already is ``.../hm3d`` or ``.../hm3d/val``), then any folder
    within a few levels named ``*-<hash>`` or ``<hash>``."""
    parts = posixpath.dirname(normalise_scene_id(scene_id)).split("/")
    folders = [scenes_root.joinpath(*parts[k:]) for k in range(len(parts) + 1)]
    name = scene_hash(scene_id)
    for depth in range(1, _SEARCH_DEPTH + 1):
        pattern = "/".join(["*"] * (depth - 1) + [f"*{name}"])
        folders.extend(sorted(p for p in scenes_root.glob(pattern) if p.is_dir() and p.name.endswith(name)))
    return folders


def find_scene_files(scenes_root: str | Path, scene_id: str) -> HM3DSceneFiles:
    """Locate ``<hash>.glb`` / ``<hash>.basis.glb`` and the semantic files of ``scene_id`` under
    ``scenes_root``: the first candidate folder holding a render mesh wins."""
    scenes_root = Path(scenes_root)
    name = scene_hash(scene_id)
    folders = _candidate_folders(scenes_root, scene_id)
    for folder in folders:
        render_glbs = tuple(p for p in (folder / f"{name}.glb", folder / f"{name}.basis.glb") if p.is_file())
        if render_glbs:
            semantic_glb, semantic_txt = folder / f"{name}.semantic.glb", folder / f"{name}.semantic.txt"
            return HM3DSceneFiles(
                scene_hash=name,
                render_glbs=render_glbs,
                semantic_glb=semantic_glb if semantic_glb.is_file() else None,
                semantic_txt=semantic_txt if semantic_txt.is_file() else None,
            )
    raise DatasetError(
        scenes_root,
        f"no {name}.glb or {name}.basis.glb for scene {normalise_scene_id(scene_id)!r} "
        f"(looked in {folders[0]} and folders named *{name} up to {_SEARCH_DEPTH} levels down)",
    )


def read_render_mesh(files: HM3DSceneFiles) -> TexturedMesh:
    """The first readable render mesh of ``files.render_glbs``; if none is, one error giving each reason
    (the first one's pointer error when every one is a Git LFS pointer)."""
    from ._gltf import read_glb

    files.reject_lfs_pointers()
    reasons = []
    for path in files.render_glbs:
        try:
            return read_glb(path)
        except DatasetError as exc:
            reasons.append(exc.describe())
    raise DatasetError(files.render_glbs[0].parent, "no readable render mesh: " + "; ".join(reasons))


def reject_input_pointers(
    scenes_root: Path, goat_dir: Path, split: str, scene_hashes: set[str] | None = None
) -> None:
    """An ``LFSPointerError`` for the first input of an import that is a Git LFS pointer: the split's
    episode files (``<split>.json.gz``, ``content/<hash>.json.gz``), then each scene's meshes and
    semantic.txt (:meth:`HM3DSceneFiles.reject_lfs_pointers`), the scenes being ``scene_hashes`` or those
    the content files are named by. Reads no file beyond its first KiB and needs none of the readers'
    libraries, so a command runs it first; what is missing or malformed is left to the readers."""
    split_dir = goat_dir / split if (goat_dir / split).is_dir() else goat_dir
    contents = [
        path
        for path in sorted((split_dir / "content").glob("*.json.gz"))
        if scene_hashes is None or path.name.split(".")[0] in scene_hashes
    ]
    reject_lfs_pointers([split_dir / f"{split_dir.name}.json.gz", *contents])
    for name in sorted(scene_hashes or {path.name.split(".")[0] for path in contents}):
        try:
            files = find_scene_files(scenes_root, name)
        except DatasetError:
            continue
        files.reject_lfs_pointers()
