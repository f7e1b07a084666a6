"""FineVLA pipeline: assets."""
