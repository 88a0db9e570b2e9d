"""Scene labelling: training a scene model, the labelling pipeline over a cloud, the voxel MRF,
and the fusion of the image detectors' per-pixel distributions into the MRF's data term."""
