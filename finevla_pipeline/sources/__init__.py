"""FineVLA pipeline: sources."""
