"""Training-free baselines evaluated on the same splits and per-query tables as the learned models."""
