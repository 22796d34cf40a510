"""Plugins that are not core: embedded local VLM providers and perception back-ends."""
