"""Files: atomic writes (a leaf module), content hashes, the cache layout. Knows nothing of meshes."""
