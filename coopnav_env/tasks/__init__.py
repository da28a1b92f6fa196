"""The task layer: scenarios (paths, obstacles, starts) and the competition built on the env."""
