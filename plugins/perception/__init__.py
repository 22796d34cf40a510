"""Perception plugins."""
