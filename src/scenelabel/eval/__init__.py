"""Evaluation: metrics, protocols, reports (arrays in, tables and plots out)."""
