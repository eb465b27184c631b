"""controlmat: tileable PBR materials from one photograph (ControlMat, TOG 2024)."""

from controlmat.errors import ControlmatError, InputError

__version__ = "0.1.0"

__all__ = ["ControlmatError", "InputError", "MaterialMaps", "__version__"]


def __getattr__(name: str):
    # MaterialMaps needs torch: imported when asked for, so that `import controlmat` (and the
    # command line's --help) stays light
    if name == "MaterialMaps":
        from controlmat.material.maps import MaterialMaps

        return MaterialMaps
    raise AttributeError(f"module 'controlmat' has no attribute {name!r}")
