"""3D line evidence: line pixels of the training views lifted to 3D, scored by multi-view stability.

Library code only (the stage registry / luigi task call it); nothing is imported here on purpose
(see ``pipeline/__init__.py``). Modules:

* :mod:`pipeline.evidence.renders`   read a render folder: cameras, depth, ``freestyle_visible`` ink;
* :mod:`pipeline.evidence.lift`      unproject line pixels with the depth maps (exact inverse of
  :func:`pipeline.geometry.cameras.project`), depth-gradient normals;
* :mod:`pipeline.evidence.stability` multi-view stability, ``build_evidence``, ``evidence.npz``, picture;
* :mod:`pipeline.evidence.chains`    chains through stable evidence, least-squares cubic Bézier fits,
  ``evidence_curves`` (the stage initialisation);
* :mod:`pipeline.evidence.select`    greedy coverage selection among candidate line curves;
* :mod:`pipeline.evidence.naive`     the naive-contours baseline (lifted contours, no optimisation);
* :mod:`pipeline.evidence.outlines`  the lifted outlines of key views as curves (outline starts, candidates);
* :mod:`pipeline.evidence.contours`  the mesh's exact contour generators as curves (final-choice candidates).
"""
