"""The dataset build: augmentation, chunk pyramids, and the parallel, resumable Zarr build."""
