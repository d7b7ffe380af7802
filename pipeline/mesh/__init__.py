"""Meshes: the OBJ reader (``obj``), format dispatch and content hash (``load``), topology counts,
repair and decimation (``repair``), the CleanMesh work (``clean``)."""
