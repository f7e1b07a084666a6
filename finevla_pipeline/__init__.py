"""FineVLA pipeline: the Dagster DAG and its library code."""
