"""What the dataset-building commands (``datasets synth``, ``datasets import ...``) share: option parsers
and the summary they print."""

from __future__ import annotations

import functools
import re
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

import click
from tqdm import tqdm

if TYPE_CHECKING:
    from ..dataset.build import BuildConfig, BuildSummary, SceneSummary, UnitResult


def parse_range(_ctx: click.Context, _param: click.Parameter, value: str) -> tuple[int, int]:
    """'MIN-MAX' (or one number) -> (min, max)."""
    match = re.fullmatch(r"(\d+)(?:-(\d+))?", value.strip())
    if not match:
        raise click.BadParameter(f"expected MIN-MAX such as 5-10 (or one number), got '{value}'")
    low = int(match.group(1))
    return low, int(match.group(2) or low)


def parse_size(_ctx: click.Context, _param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    """'WIDTHxHEIGHT' -> (width, height); None stays None (the source's own size)."""
    if value is None:
        return None
    match = re.fullmatch(r"(\d+)x(\d+)", value.strip().lower())
    if not match:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 256x256, got '{value}'")
    return int(match.group(1)), int(match.group(2))


def echo_scene(summary: SceneSummary) -> None:
    """One line per scene as it is written."""
    click.echo(summary.line())


def echo_summary(summary: BuildSummary) -> None:
    """The dataset's totals, subtasks by goal type, frames skipped and why, and notes."""
    click.echo("\n".join(summary.lines()))


class BuildBar:
    """One progress bar over a build's units (scans, HM3D scenes) and their frames (on stderr, shown on a
    terminal only): the frames written of those reported so far, and the units done of all. Its methods
    are ``progress`` and ``frame_events`` of ``build_units``; each unit done is printed
    (:func:`echo_unit`)."""

    def __init__(self, units: int) -> None:
        self.units = units
        self.done_units = 0
        self.frames: dict[tuple[str, str], tuple[int, int]] = {}
        self.bar = tqdm(total=0, unit="frame", disable=None, file=sys.stderr, desc=self._description())

    def _description(self) -> str:
        return f"{self.done_units}/{self.units} scenes"

    def frame_events(self, unit: str, scene_id: str, done: int, total: int) -> None:
        self.frames[(unit, scene_id)] = (done, total)
        self.bar.total = sum(t for _, t in self.frames.values())
        self.bar.update(sum(d for d, _ in self.frames.values()) - self.bar.n)

    def progress(self, result: UnitResult) -> None:
        self.done_units += 1
        self.bar.set_description(self._description())
        self.bar.clear()
        echo_unit(result)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def echo_unit(result: UnitResult) -> None:
    """One line per scene of a unit as it is done: kept from before, or converted now and its worker's peak
    memory."""
    for scene in result.scenes:
        if result.kept:
            how = " (kept: converted before)"
        elif result.peak_memory_mb is not None:
            how = f" (peak memory of its worker {result.peak_memory_mb:.0f} MB)"
        else:
            how = ""
        click.echo(scene.line() + how)


def build_options(
    defaults: type[BuildConfig], *, station_spacing_help: str, planned_episodes: bool = True
) -> Callable:
    """The options every dataset-building command takes (station spacing, JPEG quality, name and, for
    commands that plan their episodes, episodes, subtasks and seed), with ``defaults``' values; the command
    receives them as ``settings``, keyword arguments of its config."""

    def decorate(command: Callable) -> Callable:
        @functools.wraps(command)
        def with_settings(**options):
            names = ["station_spacing", "jpeg_quality", "name"]
            settings = {}
            if planned_episodes:
                subtasks_min, subtasks_max = options.pop("subtasks")
                settings.update(subtasks_min=subtasks_min, subtasks_max=subtasks_max)
                names += ["episodes_per_scene", "seed"]
            settings.update({name: options.pop(name) for name in names})
            return command(settings=settings, **options)

        planning = [
            click.option(
                "--episodes-per-scene",
                default=defaults.episodes_per_scene,
                show_default=True,
                help="Lifelong episodes per scene.",
            ),
            click.option(
                "--subtasks",
                default=f"{defaults.subtasks_min}-{defaults.subtasks_max}",
                show_default=True,
                callback=parse_range,
                help="Subtasks per episode MIN-MAX, drawn uniformly (GOAT-Bench: 5-10).",
            ),
            click.option(
                "--seed", default=defaults.seed, show_default=True, help="Same seed, byte-identical files."
            ),
        ]
        options = planning if planned_episodes else []
        options += [
            click.option(
                "--station-spacing",
                default=defaults.station_spacing,
                show_default=True,
                help=station_spacing_help,
            ),
            click.option(
                "--jpeg-quality",
                default=defaults.jpeg_quality,
                show_default=True,
                help="JPEG quality of RGB images.",
            ),
            click.option(
                "--name", default=defaults.name, show_default=True, help="Dataset name in dataset.json."
            ),
        ]
        for option in reversed(options):
            with_settings = option(with_settings)
        return with_settings

    return decorate
