"""Readers and writers for the files of this field: PCD, PLY, meshes, RGB-D frames, model files."""
