"""Where the model shipped inside the package lives (a source checkout or a build may lack
it: then every command that needs a model says so and asks for --model DIR)."""

from __future__ import annotations

from pathlib import Path

from controlmat.errors import InputError

SHIPPED = Path(__file__).resolve().parent.parent / "assets" / "model"


def default_model_dir() -> Path:
    """The shipped model's folder, or a clear error where it is missing."""
    if not (SHIPPED / "bundle.json").is_file():
        raise InputError(
            f"the shipped model is missing ({SHIPPED}): pass --model DIR "
            "(a bundle from `controlmat export-model`, or `controlmat init-model -o DIR` for an "
            "untrained one to try the pipeline)")
    return SHIPPED
