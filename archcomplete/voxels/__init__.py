"""Voxel grids on disk and on screen: npz files, previews."""
