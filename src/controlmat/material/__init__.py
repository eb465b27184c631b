"""Materials: MaterialMaps (conventions), map files and presets, exports."""

from controlmat.material.maps import MaterialMaps

__all__ = ["MaterialMaps"]
