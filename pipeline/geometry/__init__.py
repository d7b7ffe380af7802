"""Geometry in the normalised frame: cameras (the one convention), cubic Bézier curves, surface
sampling and distance to the mesh."""
