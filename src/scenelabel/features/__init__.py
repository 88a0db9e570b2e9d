"""Features: batch OMP and K-SVD sparse coding, HMP3D over voxel grids and HMP2D over RGB-D
images with max pooling, and the segment features (colour histograms, shape and context features, 2D and 3D SIFT with a
bag-of-words codebook)."""
