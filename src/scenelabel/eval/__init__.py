"""Evaluation: metrics, cross-validation folds, label mappings between id schemes, plain-text
tables, confusion-matrix PNGs and JSON reports, and renders of labelled scenes (PNG,
interactive HTML page); arrays in, tables and pictures out."""
