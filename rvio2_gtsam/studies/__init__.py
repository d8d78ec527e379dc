"""Studies over many runs: the Monte Carlo runner and its statistics."""
