"""wir3d: abstract 3D shapes into sparse 3D cubic Bezier curves (the WIR3D method).

The library is importable without luigi; ``tasks/`` wires it into a cached pipeline. See
``docs/ARCHITECTURE.md`` for the conventions (frames, cameras, image layout) every module follows.
Nothing is imported here on purpose: Blender's ``bpy`` must be imported before ``pymeshlab`` in any
process that uses both, so heavy modules are imported only where they are used.
"""
