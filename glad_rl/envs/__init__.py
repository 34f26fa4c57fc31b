"""G1 locomotion environment, terrain and physics backends."""
