"""Research tools: the in-process co-simulation, the paper's experiments, FESO analysis."""
