"""Experiments: the shape benchmarks (PSB, ModelNet), the real-scene check on mOSD, the
segment paper's protocol, and the demo."""
