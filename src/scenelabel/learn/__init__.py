"""Classifiers on features: calibrated linear-SVM voxel classifiers, sliding-window image
detectors over RGB-D frames, an RBF SVM with grid search, chi-squared kNN, and the trained scene
model that holds them."""
