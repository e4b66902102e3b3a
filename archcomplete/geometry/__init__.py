"""Geometry: ingest house files into labelled parts, and voxelise them solid.

The main entry points, imported lazily (config imports the label rules from here):
``load_parts``, ``Part``, ``LABELS``, ``voxelize_parts``, ``VoxelGrid``.
"""

_EXPORTS = {
    "load_parts": "archcomplete.geometry.ingest",
    "Part": "archcomplete.geometry.part",
    "LABELS": "archcomplete.geometry.part",
    "voxelize_parts": "archcomplete.geometry.voxelize",
    "VoxelGrid": "archcomplete.geometry.voxelize",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
