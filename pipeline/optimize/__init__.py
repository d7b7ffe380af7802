"""The optimisation of one stage: the loop (``loop``), the view schedule, checkpoints."""
