"""The ScanNet source: ScanNet v2 scan folders as downloaded (the ``.sens`` stream) or with their
SensReader export, imported into format v1.

``import_scannet(open_scans(find_scans(SCANS)), OUT, ScanNetConfig(...))`` converts each scan
(``_scan``): its recorded frames (``_frames``, ``_sens``: colour registered to the depth camera at the output
size, depth in metres, poses in the y-up world, invalid poses skipped and counted), its annotated mesh
(``_ply``, ``_annotation``: instance id = objectId + 1, categories through the label map) and its meta
(``_meta``: axisAlignment, sceneType). The pipeline (``msgnav_replay.dataset.build``) groups the
trajectory into stations, builds the nav map from the mesh, computes viewpoints and plans episodes whose
routes replay the recording.
"""

from typing import TYPE_CHECKING

from ._config import ScanNetConfig

if TYPE_CHECKING:
    from ._import import find_scans, import_scannet, open_scans

__all__ = ["ScanNetConfig", "find_scans", "import_scannet", "open_scans"]


def __getattr__(name: str):
    """The importer (open3d and all) is imported on first use, so that reading ScanNetConfig's defaults
    (e.g. for the command line's help) stays cheap."""
    if name in ("find_scans", "import_scannet", "open_scans"):
        from . import _import

        return getattr(_import, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
