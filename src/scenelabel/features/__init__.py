"""Features: sparse coding (OMP, K-SVD, HMP3D/HMP2D), pooling, histograms, SIFT bag-of-words."""
