"""Package discovery; all other metadata is in setup.cfg.

Three top-level folders of the repository install under package names:
``plugins/`` as ``msgnav_plugins``, ``prompts/`` as ``msgnav_replay.prompts`` and ``configs/`` (the
protocol profiles) as ``msgnav_replay.configs``.
"""

from setuptools import find_packages, setup

packages = find_packages(include=["msgnav_replay", "msgnav_replay.*"])
packages += ["msgnav_plugins"] + [f"msgnav_plugins.{name}" for name in find_packages("plugins")]
packages += ["msgnav_replay.prompts", "msgnav_replay.configs"]

setup(
    packages=packages,
    package_dir={
        "msgnav_plugins": "plugins",
        "msgnav_replay.prompts": "prompts",
        "msgnav_replay.configs": "configs",
    },
)
