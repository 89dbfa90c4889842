"""Shared fixtures: float64 and the console scripts' XLA settings (the package sets
neither on import), a persistent compilation cache, and jitted functions shared across
the session (compile time dominates a JAX test suite)."""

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

m.configure_cpu(devices=False)  # XLA settings before any computation; one device, as the tests assume
# The backend starts now, on those settings: a command called in-process later (which sets
# one device per core in XLA_FLAGS) would otherwise give a worker whose first test it is
# two devices, and tests that assume one would fail by the order the files ran in.
jax.devices()

FILE_SECONDS = {
    "test_tuning.py": 624, "test_identify.py": 318, "test_rosenbrock.py": 201, "test_validity.py": 129,
    "test_simulate.py": 128, "test_readme.py": 81, "test_cli.py": 80, "test_fit_quality.py": 72,
    "test_dynamics.py": 69, "test_batch.py": 68, "test_operability.py": 52, "test_xla.py": 51,
    "test_presets.py": 46, "test_spectral.py": 36, "test_starts.py": 34, "test_reproduce.py": 31,
    "test_cli_cases.py": 27, "test_grad.py": 26, "test_initial_state.py": 24, "test_multihost.py": 23,
}
"""Each long test file's test time, s (the sum of its tests' times in a run of the
whole suite with an empty compilation cache, 2 workers, 2026-12-25): the files run
longest first, so that the workers of `-n auto --dist loadfile
--no-loadscope-reorder` (pyproject.toml), which take the files in collection order,
finish together (that run: 2,298 s of tests in 1,193 s). xdist's own order, by the
number of tests in a file, started long files last: 1,387 s of tests on one worker
against 1,230 on the other, and the run took 1,407 s (2026-12-21). Other files follow
in their own order."""


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))  # stable: a file's order kept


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
