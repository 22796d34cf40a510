"""Options shared by the commands that build a configuration (``eval``, ``graph``, ``prompts``), and the Ray
cluster's address that ``eval`` and ``datasets import goat-hm3d`` take alike."""

from __future__ import annotations

from collections.abc import Callable

import click

PROMPTS_OPTION = click.option(
    "--prompts",
    "prompts_dir",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="A folder of templates overriding the bundled ones by file name.",
)
"""``--prompts DIR`` (``prompts_dir``): ``eval``'s and the ``prompts`` commands' template folder."""

RAY_ADDRESS_OPTION = click.option(
    "--ray-address", default=None, help="Ray cluster to join (default $RAY_ADDRESS, else a local one)."
)
"""``--ray-address ADDR`` (``ray_address``) of ``--executor ray``."""


def config_options(example: str) -> Callable:
    """``--protocol NAME``, ``--config FILE`` and repeatable ``--set KEY=VALUE``, passed on as ``protocol``,
    ``config_file`` and ``overrides`` (applied in that order: the profile, the file, the overrides).

    Args:
        example: an override shown in the help, e.g. ``vvd.radii=[0.5,1.0]``.
    """

    def decorate(command: Callable) -> Callable:
        command = click.option(
            "--set",
            "overrides",
            multiple=True,
            metavar="KEY=VALUE",
            help=f"Override one setting, e.g. --set {example} (repeatable).",
        )(command)
        command = click.option(
            "--protocol",
            default=None,
            metavar="NAME",
            help="Protocol profile: paper, msgnav-code, default (configs/NAME.toml, shipped with the "
            "package; docs/protocols.md), or a path to such a .toml file. Default: default.",
        )(command)
        return click.option(
            "--config",
            "config_file",
            type=click.Path(dir_okay=False, exists=True),
            default=None,
            help="JSON or TOML config file (sections as in msgnav_replay/config.py; [perception] also "
            "takes its plugin's options).",
        )(command)

    return decorate
