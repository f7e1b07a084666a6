"""FineVLA pipeline: mixtures."""
