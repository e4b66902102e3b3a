"""Prefect flows: thin wrappers, each task calling one library function."""
