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
    "test_tuning.py": 778, "test_identify.py": 608, "test_presets.py": 176, "test_validity.py": 166,
    "test_simulate.py": 144, "test_fit_quality.py": 123, "test_starts.py": 108, "test_dynamics.py": 87,
    "test_cli.py": 83, "test_batch.py": 79, "test_rosenbrock.py": 164, "test_readme.py": 75,
    "test_initial_state.py": 35,  # measured alone, one worker, 2026-12-24
    "test_spectral.py": 45,  # likewise
    "test_operability.py": 100, "test_cli_census_subprocess.py": 21,  # measured beside other work, 2026-12-25
    "test_schedule.py": 15,  # likewise
}
"""Each long test file's test time, s (measured with an empty compilation cache, 2
workers, 2026-12-21): the files run longest first, so that the workers of `-n auto
--dist loadfile --no-loadscope-reorder` (pyproject.toml), which take the files in
collection order, finish together. xdist's own order, by the number of tests in a
file, started long files last: 1,387 s of tests on one worker against 1,230 on the
other, and the run took 1,407 s; in this order 1,299 against 1,290, and 1,323 s. Other
files follow in their own order."""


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
