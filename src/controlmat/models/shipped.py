"""Where the model shipped inside the package lives (absent until the training issue
ships one)."""

from __future__ import annotations

from pathlib import Path

from controlmat.errors import InputError

SHIPPED = Path(__file__).resolve().parent.parent / "assets" / "model"


def default_model_dir() -> Path:
    """The shipped model's folder, or a clear error while none is shipped."""
    if not (SHIPPED / "bundle.json").is_file():
        raise InputError(
            "no trained model is shipped with this version of controlmat yet: pass --model DIR "
            "(a bundle from `controlmat export-model`, or `controlmat init-model -o DIR` for an "
            "untrained one to try the pipeline)")
    return SHIPPED
