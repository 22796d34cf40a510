"""Embedded local VLM providers (`local/<name>` models, asked by the client directly)."""
