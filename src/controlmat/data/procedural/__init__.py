"""Tileable procedural building blocks and material recipes."""
