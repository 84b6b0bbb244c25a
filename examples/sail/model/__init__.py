"""The reference SAIL predictor: its layers, the lane encoder, the mode scorer, the task loss
and the constant-velocity baseline."""
