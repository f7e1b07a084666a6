"""FineVLA pipeline: review."""
