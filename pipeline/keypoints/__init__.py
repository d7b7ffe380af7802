"""Keypoints: files a user passes (``files``), their projection and weight maps (``maps``); later detection."""
