"""Off-line analysis: the in-process closed loop, metrics, the paper's Section 4 and the
flight-log tools."""
