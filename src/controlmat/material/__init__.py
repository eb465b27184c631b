"""Materials: MaterialMaps (conventions), map files and presets, exports."""

__all__ = ["MaterialMaps"]


def __getattr__(name: str):
    # imported when asked for: MaterialMaps needs torch, the presets and image files do not
    if name == "MaterialMaps":
        from controlmat.material.maps import MaterialMaps

        return MaterialMaps
    raise AttributeError(f"module 'controlmat.material' has no attribute {name!r}")
