"""The encoder modes a run may ask for (a leaf module: the config schema reads it without torch)."""

MODES = ("auto", "clip", "lines", "clip-random")
