"""Readers and writers: PCD, PLY, meshes, RGB-D frames and camera files, Cornell clouds,
segment datasets, model folders; every write is atomic."""
