"""Benchmarks of mtaps_jax against a SciPy baseline (docs/model.md, sections 4 and 5).

Every benchmark runs as the console scripts do: float64 and XLA's CPU settings
(`mtaps_jax.configure_cpu`, on one device), set here before any computation (a benchmark's own
subprocess sets XLA_FLAGS itself where it compares settings)."""

import jax

import mtaps_jax

jax.config.update("jax_enable_x64", True)
mtaps_jax.configure_cpu(devices=False)
