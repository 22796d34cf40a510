"""``msgnav-replay graph``: build the M3DSG over a replay and print its statistics (paper 3.2). The rooms are
resolved for the config's model as ``eval`` resolves them (``perception.rooms``)."""

from __future__ import annotations

import json
import logging

import click

from ..names import DEFAULT_PROTOCOL, GRAPH_VARIANTS
from ._options import config_options


@click.command()
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--scene", "scene_id", required=True, help="Scene id (as in dataset.json).")
@click.option(
    "--route",
    "episode_id",
    default=None,
    help="Replay this episode's recorded routes (default: every frame of the scene in id order).",
)
@click.option(
    "--variant",
    type=click.Choice(GRAPH_VARIANTS),
    default=None,
    help="Scene-graph variant (paper Table 4); default from the config.",
)
@click.option("--perception", "plugin", default=None, help="Perception plugin (default from the config: gt).")
@config_options("graph.voxel_size=0.025")
@click.option(
    "--save",
    "save_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write the graph here (Parquet; read back with load_graph).",
)
@click.option(
    "--picture",
    "picture_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write a top-down PNG of objects, edges and the camera path.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as one JSON object.")
def graph(
    dataset: str,
    scene_id: str,
    episode_id: str | None,
    variant: str | None,
    plugin: str | None,
    protocol: str | None,
    config_file: str | None,
    overrides: tuple[str, ...],
    save_path: str | None,
    picture_path: str | None,
    as_json: bool,
) -> None:
    """Build the scene graph of a scene of DATASET over a replay and print its statistics."""
    from ..config import ConfigError, load_config
    from ..dataset import Dataset, DatasetError
    from ..graph import (
        association_quality,
        count_instance_views,
        graph_statistics,
        save_graph,
        save_top_down,
    )
    from ..perception import PerceptionError, load_perception, observe
    from ..replay import graph_builder, resolve_admission, resolve_rooms
    from ..vlm import LocalProviderError

    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    try:
        plugin_override = () if plugin is None else (f"perception.plugin={plugin}",)
        config = resolve_rooms(
            load_config(config_file, (*overrides, *plugin_override), protocol=protocol or DEFAULT_PROTOCOL)
        )
        if variant is not None:
            config.graph.variant = variant
        data = Dataset(dataset)
        config = resolve_admission(config, data.info)
        scene = data.scene(scene_id)
        episode = None
        if episode_id is not None:
            matches = [e for e in data.episodes if e.episode_id == episode_id]
            if not matches or matches[0].scene != scene_id:
                raise click.ClickException(f"no episode '{episode_id}' in scene '{scene_id}'")
            episode = matches[0]
        perception = load_perception(config.perception.plugin, config.perception, scene)
        builder = graph_builder(config, perception, scene)
        records = _replayed_records(scene, episode)
        instance_images = []
        for record in records:
            frame = observe(perception, scene.load_frame(record))  # the plugin's sensor model, once
            if frame.instances is not None:
                instance_images.append(frame.instances)
            builder.add_frame(frame)
    except (ConfigError, DatasetError, LocalProviderError, PerceptionError) as error:
        raise click.ClickException(str(error)) from None

    result: dict = {
        "scene": scene_id,
        "route": episode_id,
        "variant": config.graph.variant,
        "perception": perception.name,
        "rooms": config.perception.rooms,
        **graph_statistics(builder.graph),
        "warnings": dict(sorted(builder.warnings.items())),
        "filtered": dict(sorted(builder.filtered.items())),
    }
    if scene.objects and instance_images:
        views = count_instance_views(instance_images, config.perception.min_mask_pixels)
        quality = association_quality(builder.graph, scene.objects, views)
        result["association"] = {name: getattr(quality, name) for name in quality.__dataclass_fields__}
    if save_path:
        result["saved"] = str(save_graph(builder.graph, save_path))
    if picture_path:
        result["picture"] = str(
            save_top_down(builder.graph, picture_path, _camera_positions(records), navmap=scene.navmap)
        )
    if as_json:
        click.echo(json.dumps(result, indent=2, default=float))
        return
    for key, value in result.items():
        if isinstance(value, dict):
            click.echo(f"{key}:" + ("" if value else " none"))
            for name, item in value.items():
                click.echo(f"  {name}: {item:.3f}" if isinstance(item, float) else f"  {name}: {item}")
        else:
            click.echo(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")


def _replayed_records(scene, episode) -> list:
    """The frames a route-mode replay of ``episode`` observes (the stations of its routes, each once, in
    order), or every frame of the scene in frame-id order when ``episode`` is None."""
    if episode is None:
        return [scene.frames[frame_id] for frame_id in sorted(scene.frames)]
    from ..replay import route_stations

    return [
        record for station in route_stations(episode) for record in scene.frames_by_station.get(station, [])
    ]


def _camera_positions(records):
    """Camera centres (pose translation) of frames, float64 [N, 3]."""
    import numpy as np

    return np.array([record.pose[:3, 3] for record in records], dtype=np.float64).reshape(-1, 3)
