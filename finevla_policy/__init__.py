"""FineVLA steerable policy (encoders, heads, training, evaluation) and the sim suite."""
