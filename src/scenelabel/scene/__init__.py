"""Scene labeling: the pipeline over a cloud, the voxel MRF, 2D detectors."""
