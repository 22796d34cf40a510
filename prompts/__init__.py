"""Bundled Jinja prompt templates (installed as msgnav_replay.prompts)."""
