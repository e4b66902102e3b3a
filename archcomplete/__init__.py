"""ArchComplete: 3D architectural design generation, from house files to voxel designs."""

__version__ = "0.1.0"
