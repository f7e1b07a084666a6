"""FineVLA pipeline: annotate."""
