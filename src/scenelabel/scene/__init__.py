"""Scene labelling: training a scene model, the labelling pipeline over a cloud, the voxel MRF.

The pipeline and the MRF take per-point probabilities of RGB-D image detectors as an
optional input; no image detector is built here."""
