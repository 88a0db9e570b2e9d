"""Experiments that reproduce the papers: shape benchmarks, scene benchmarks, segment protocols, the demo."""
