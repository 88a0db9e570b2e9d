"""Classifiers on features: linear and RBF SVMs, chi-squared kNN, probability calibration."""
