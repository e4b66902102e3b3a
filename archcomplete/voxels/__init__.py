"""Voxel grids on disk and on screen: npz files, previews, clean-up."""

from archcomplete.voxels.regularise import cleanup

__all__ = ["cleanup"]
