"""FineVLA pipeline: bench."""
