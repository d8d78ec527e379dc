"""Package data: the EuRoC V1_01_easy ground truth of the first 31 s (see its header)."""
