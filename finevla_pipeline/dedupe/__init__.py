"""FineVLA pipeline: dedupe."""
