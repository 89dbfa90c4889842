"""Benchmarks of mtaps_jax against a SciPy baseline (docs/model.md, sections 4 and 5)."""
