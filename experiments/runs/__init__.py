"""A training run: its folder and records, the training loop, its environments and its
evaluation episodes."""
