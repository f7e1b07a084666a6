"""FineVLA pipeline: canonical."""
