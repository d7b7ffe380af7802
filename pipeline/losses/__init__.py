"""Losses: the ``ImageLoss`` protocol (``base``), the weight-free line loss, the CLIP semantic loss and
its augmentations, the regularisers."""
