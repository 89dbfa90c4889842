"""The batch engine (`analysis.engine`): independent solves (`lax.map`, in a
`shard_map` over several devices) and the vmapped solve give the same values, in the
members' order, under `jit` and `jacfwd`; the backend picks, the caller overrides.
The engines on the simulator itself: tests/test_batch.py (one device here, four in
`test_sharded_equals_single_device`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax._errors import ParameterError
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.analysis import engine as _engine

ROUNDING = 1e-14
"""The same arithmetic on each member either way: equal to rounding."""
ENGINE_RTOL = 1e-4
"""An adaptive solve under each engine (tests/test_batch.py's `ENGINE_RTOL`): its step
sequence may part at a rounding-level difference, so the results agree to the
solver's tolerance."""


def _f(a):
    x, y = a
    return {"s": jnp.sin(x) * y, "v": jnp.stack([x, y * y])}


def test_the_engines_agree_in_the_members_order():
    xs = (jnp.linspace(0.0, 2.0, 7), jnp.arange(7.0))
    ref = jax.vmap(_f)(xs)
    for engine in _engine.ENGINES:
        out = _engine.batch_apply(_f, xs, engine=engine)
        for k in ref:
            np.testing.assert_allclose(out[k], ref[k], rtol=ROUNDING, atol=ROUNDING, err_msg=f"{engine} {k}")


def test_the_engines_are_traceable_under_jit_and_jacfwd():
    f = lambda x: jnp.sum(_engine.batch_apply(lambda a: a ** 3, x, engine="map"))  # noqa: E731
    x = jnp.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(jax.jit(f)(x), np.sum(np.asarray(x) ** 3), rtol=ROUNDING)
    np.testing.assert_allclose(jax.jacfwd(f)(x), 3 * np.asarray(x) ** 2, rtol=ROUNDING)
    np.testing.assert_allclose(jax.grad(f)(x), 3 * np.asarray(x) ** 2, rtol=ROUNDING)


def test_the_backend_picks_and_the_caller_overrides():
    assert _engine.default_engine("cpu") == "map"
    assert _engine.default_engine("gpu") == "vmap" and _engine.default_engine("tpu") == "vmap"
    assert _engine.check_engine(None) == _engine.default_engine()
    assert _engine.check_engine("vmap") == "vmap"
    with pytest.raises(ParameterError, match=r"engine = 'pmap'; choose from map, vmap"):
        _engine.check_engine("pmap")


def test_members_of_different_counts_are_an_error():
    with pytest.raises(ParameterError, match=r"share their leading \(member\) axis, got sizes \[2, 3\]"):
        _engine.batch_apply(_f, (jnp.zeros(2), jnp.zeros(3)), engine="map")


def test_evaluate_batch_on_either_engine(prototype):
    batch, _ = _batch.grid(prototype, seas=("stewart-table2",), controls=("mtaps",), K=(1500.0, 3000.0))
    ts = m.save_times(10.0, 10.0)
    by = {e: _batch.evaluate_batch(batch, ts, engine=e) for e in _engine.ENGINES}
    for k, v in by["map"].items():
        a, b = np.asarray(v, float), np.asarray(by["vmap"][k], float)
        assert np.array_equal(np.isfinite(a), np.isfinite(b)), k
        f = np.isfinite(a)
        assert np.all(np.abs(a[f] - b[f]) <= ENGINE_RTOL * np.maximum(1.0, np.abs(b[f]))), k
    with pytest.raises(ParameterError, match="choose from map, vmap"):
        _batch.evaluate_batch(batch, ts, engine="loop")
