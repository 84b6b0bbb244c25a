"""The reference SAIL predictor: data sources, model, training, evaluation, report and the
studies (ETH/UCY, the generated world)."""
