"""controlmat: tileable PBR materials from one photograph (ControlMat, TOG 2024)."""

from controlmat.errors import ControlmatError, InputError
from controlmat.material.maps import MaterialMaps

__version__ = "0.1.0"

__all__ = ["ControlmatError", "InputError", "MaterialMaps", "__version__"]
