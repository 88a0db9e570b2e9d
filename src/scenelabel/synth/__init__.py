"""Synthetic training data: procedural and CAD models, virtual scenes, ray-cast capture,
training windows and model galleries."""
