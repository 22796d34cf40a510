"""Protocol profiles and other configuration files (installed as msgnav_replay.configs): ``--protocol NAME``
loads ``NAME.toml``."""
