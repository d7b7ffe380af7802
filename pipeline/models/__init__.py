"""Networks and their weights: weight discovery, CLIP encoders, encoder modes, LPIPS, the neural SDF (``sdf``),
and the run's device (``device``)."""
