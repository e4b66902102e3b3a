"""ArchComplete: 3D architectural design generation, from house files to voxel designs."""

# pymeshlab must be loaded before trimesh's dependencies: in the other order its bundled
# libraries corrupt the heap of the process, which glibc reports when a Dask worker exits
# ("malloc_consolidate(): unaligned fastbin chunk detected"). Import it first, once.
import pymeshlab  # noqa: F401  (isort: skip)

__version__ = "0.1.0"
