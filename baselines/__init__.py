"""Clean reimplementations of the offline-RL baselines SPOT is compared with."""
