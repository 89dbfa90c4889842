"""Forward-mode derivatives (`mtaps_jax.model.grad.value_and_jacfwd`): the tuner's kind of
loss, a batch over seas and controls with respect to the log of the four gains, by
forward mode equals reverse mode and central finite differences."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.model.grad import value_and_jacfwd

GAINS = ("K", "B", "Ki", "Ko")
MODES_RTOL = 1e-6  # forward and reverse differentiate the same discrete solve: round-off and
# the adjoint's own solve of the same tolerance (rtol 1e-10)
FD_RTOL = 1e-5  # central differences, step 1e-4 in the log: truncation ~1e-8, solver ~1e-10/1e-4
FD_STEP = 1e-4
TIGHT = dict(rtol=1e-10, atol=1e-12)


def _batch():
    runs = []
    for i, (sea, control) in enumerate([("ss3", "mtaps"), ("ss3", "hmclm"), ("ss4", "mtaps"), ("ss4", "hmclm")]):
        p = dataclasses.replace(m.preset("full-scale", sea, control), smooth=True)
        runs.append(m.set_param(p, "L1", float(p.bodies.L1) * (1 + 0.05 * i)))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *runs)


def _loss(batch, solver):
    ts = m.save_times(9.0, 10.0)
    window = ts >= 6.0
    y0 = m.initial_sway_deg(theta1=5.0, psi1=2.0, theta2=5.0, psi2=2.0)

    def loss(x):
        def one(p):
            for i, name in enumerate(GAINS):
                p = m.set_param(p, name, jnp.exp(x[i]), edge_units=False)
            q = m.simulate(p, ts, y0, solver=solver).q
            return jnp.sum(jnp.where(window[:, None], q * q, 0.0))

        return jnp.mean(jax.vmap(one)(batch))

    return loss


@pytest.fixture(scope="module")
def derivatives():
    b = _batch()
    p0 = jax.tree_util.tree_map(lambda a: a[0], b)
    x0 = jnp.log(jnp.asarray([float(m.PARAMETERS[n].get(p0)) for n in GAINS]))
    fwd = jax.jit(lambda x: value_and_jacfwd(_loss(b, m.SolverConfig(adjoint="forward", **TIGHT)), x))
    value, g_fwd = fwd(x0)
    g_rev = jax.jit(jax.grad(_loss(b, m.SolverConfig(**TIGHT))))(x0)
    return b, x0, float(value), np.asarray(g_fwd), np.asarray(g_rev)


def test_forward_mode_equals_reverse_mode(derivatives):
    _, _, _, g_fwd, g_rev = derivatives
    assert g_fwd.shape == (4,)
    np.testing.assert_allclose(g_fwd, g_rev, rtol=MODES_RTOL, atol=0)


def test_forward_mode_matches_central_differences(derivatives):
    b, x0, value, g_fwd, _ = derivatives
    f = jax.jit(_loss(b, m.SolverConfig(**TIGHT)))
    assert value == pytest.approx(float(f(x0)), rel=1e-12)
    for i, name in enumerate(GAINS):
        e = jnp.zeros(4).at[i].set(FD_STEP)
        fd = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * FD_STEP)
        assert g_fwd[i] == pytest.approx(fd, rel=FD_RTOL), name


def test_jacobian_shape_and_aux():
    f = lambda x: (jnp.stack([jnp.sin(x[0]) * x[1], x[0] ** 2, 3 * x[1]]), x.sum())  # noqa: E731
    x = jnp.array([0.3, 2.0])
    (value, aux), jac = value_and_jacfwd(f, x, has_aux=True)
    np.testing.assert_allclose(jac, jax.jacfwd(lambda x: f(x)[0])(x), rtol=1e-15)
    assert float(aux) == pytest.approx(2.3) and value.shape == (3,)
