"""Embedded local VLM providers (litellm custom providers)."""
