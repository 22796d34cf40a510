"""Perception plugins found by name: entry points of group ``msgnav_replay.perception``.

A plugin turns a frame and the current vocabulary into detections (paper 3.2,
Object Update; the paper uses YOLO-World + SAM + CLIP). It is a class built as
``Plugin(config, scene: Scene)`` with a ``name`` and
``detect(frame, vocabulary) -> list[Detection]``. It may also define
``observe(frame) -> Frame``, the frame as its sensor model sees it (the ``gt``
plugin adds depth noise and pose drift there), applied once where a frame enters the replay, so the graph
and the explored map see the same observed frame. A plugin that recognises rooms itself (a detector prompted
with room types, as the paper's YOLO-World) may define ``recognise_room(frame, detections) -> str | None``:
with ``perception.rooms=observed`` it names the frame's room instead of the embedded recogniser
(``_rooms``). The rooms a plugin puts on its detections reach the graph only with ``ground-truth``.

A plugin declares its options as its ``config_class``: a subclass of
``PerceptionConfig`` decorated with ``msgnav_replay.config.config_section``,
whose fields are set as ``perception.<option>`` and recorded in the run
manifest; ``config`` is an instance of it. The built-ins (``gt``,
``yolo-world``) are entry points of this distribution like any other, so an
installed plugin registering one of their names replaces it
(``msgnav_replay.entry_points`` has the rule).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from ..config import PerceptionConfig, perception_config_class
from ..dataset import Frame, Scene
from ..entry_points import PERCEPTION_GROUP, PluginError, PluginSource, find_plugin, load_plugin, plugin_names
from ._types import Detection

ENTRY_POINT_GROUP = PERCEPTION_GROUP


class PerceptionError(RuntimeError):
    """A plugin that cannot be found or started (unknown name, missing weights, missing extra)."""


@runtime_checkable
class Perception(Protocol):
    name: str

    def detect(self, frame: Frame, vocabulary: Sequence[str]) -> list[Detection]: ...


def observe(perception: Perception, frame: Frame) -> Frame:
    """The frame as the plugin's sensor model sees it: ``perception.observe(frame)`` if it has one, else
    ``frame``."""
    hook = getattr(perception, "observe", None)
    return hook(frame) if callable(hook) else frame


def available_perception() -> list[str]:
    """Names of the installed plugins (built-ins included), sorted."""
    return plugin_names(PERCEPTION_GROUP)


def perception_source(name: str) -> PluginSource:
    """Which distribution (and version, and entry point target) provides the plugin ``name``.

    Raises:
        PerceptionError: no plugin ``name``, or two third-party distributions register it.
    """
    try:
        return find_plugin(PERCEPTION_GROUP, name)
    except PluginError as error:
        raise PerceptionError(str(error)) from None


def load_perception(name: str, config: PerceptionConfig, scene: Scene) -> Perception:
    """Build the plugin called ``name`` for ``scene`` with ``config``, an instance of its ``config_class``
    (``config.perception`` of a config whose ``perception.plugin`` is ``name``).

    Raises:
        PerceptionError: no plugin ``name`` (or two third-party ones), or ``config`` holds another
            plugin's options.
    """
    try:
        plugin_class, source = load_plugin(PERCEPTION_GROUP, name)
        expected = perception_config_class(name)
    except PluginError as error:
        raise PerceptionError(str(error)) from None
    if not isinstance(config, expected):
        raise PerceptionError(
            f"perception plugin '{name}' ({source.distribution} {source.version}) takes "
            f"{expected.__name__} options, got {type(config).__name__} (plugin '{config.plugin}'): "
            f"set perception.plugin={name} in the config"
        )
    return plugin_class(config, scene)
