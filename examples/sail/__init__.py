"""The reference SAIL predictor: data sources, model and entry points (work in progress)."""
