"""Synthetic training data: CAD and procedural models, virtual scenes, ray-cast capture, windows."""
