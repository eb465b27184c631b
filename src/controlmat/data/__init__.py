"""Training data: procedural materials, photo synthesis, datasets."""
