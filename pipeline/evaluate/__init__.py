"""Quality numbers of a result, exactly as defined in ``shared/notes/metrics.md`` (binding):
3D metrics (``geometry``), line chamfer (``chamfer``), line precision / recall and the tangle statistics
(``lines``), perceptual metrics where pretrained weights exist (``perceptual``)."""
