"""Training on `LongTailObjective` (`trainer`) and the checkpoints it resumes from."""
