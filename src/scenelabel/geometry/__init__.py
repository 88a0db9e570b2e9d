"""Geometry on point clouds and voxels: normals, voxelisation, planes, segments, windows."""
