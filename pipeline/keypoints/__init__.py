"""Keypoints: files a user passes (``files``), their projection and weight maps (``maps``), detection by
back-projected features and KMeans (``detect``) with the geometric features used without CLIP (``features``)."""
