"""Shared fixtures: float64, a persistent compilation cache, and jitted functions
shared across the session (compile time dominates a JAX test suite)."""

import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("MTAPS_JAX_CACHE", str(Path(__file__).resolve().parent.parent / ".jax-cache"))
if _cache != "off":
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ.setdefault("MTAPS_JAX_CACHE", _cache)

import pytest  # noqa: E402

import mtaps_jax as m  # noqa: E402


@pytest.fixture(scope="session")
def simulate_jit():
    """`simulate` jitted once for the session (a new SolverConfig recompiles)."""
    return jax.jit(m.simulate, static_argnames=())


@pytest.fixture(scope="session")
def prototype():
    return m.preset("prototype", "stewart-table2", "mtaps")


@pytest.fixture(scope="session")
def full_scale():
    return m.preset("full-scale", "ss3", "mtaps")
