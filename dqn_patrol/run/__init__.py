"""The training run: the one Algorithm-1 loop over K seeds, its records and its checkpoints."""
