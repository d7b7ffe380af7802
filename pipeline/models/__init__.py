"""Networks and their weights: weight discovery, CLIP encoders, encoder modes, LPIPS (later: the neural SDF)."""
