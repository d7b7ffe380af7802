"""Applications of the curves (paper §4.3 and supplement): curve-handle deformation (``deform``, ``edits``)
and keypoint detail refinement (``refine``); ``result`` opens a finished result folder for them,
``outputs`` writes what they produce, ``settings`` holds their knobs. The luigi tasks ``Refine`` and
``Deform`` are in ``tasks/apps.py``."""
