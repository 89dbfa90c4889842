"""The model linearised at rest (analysis.linear) against central differences of the
exact law: the tension law's lines rest on their band's lower bound and their ramp's
kink, where only a derivative taken as the law's two sides agree gives the loop's
stiffness and damping (model.control.into_band)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis.linear import _field_at_rest, modes, state_matrix

FD_STEP = 1e-6
"""rad, rad/s: the central differences' step, inside every line's linear range (the
ramp's kink is at 0, the band's top some degrees away) so that each side of a
difference sees one side of the kink; its truncation error O(step^2 f''') is below
1e-10 of the entries."""
PENDULUM_RTOL = 0.05
"""The compound pendulum on the cable's angle alone against the model: the lines pull
at the ASPD along their own directions, not along the sway's, and the beam's share of
the inertia moves with the clamp's geometry (a few %); a law that added half its
gains (as the derivative of `jnp.clip` on the band's bound made it) is 25 % off."""
FD_RTOL = 1e-6
"""The Jacobian against its central differences: their round-off, 1e-16 / 1e-6 of the
largest entries."""


@pytest.mark.parametrize("preset", ["prototype", "full-scale"])
@pytest.mark.parametrize("control", ["none", "mtaps", "hmclm"])
@pytest.mark.parametrize("rigid", [1, 0])
def test_the_state_matrix_is_the_exact_law_s_central_differences(preset, control, rigid):
    p = m.set_param(m.preset(preset, "calm", control), "rigid_clamp", rigid)
    f, z0 = _field_at_rest(p)
    f = jax.jit(f)
    n = z0.shape[0]
    fd = np.stack([(np.asarray(f(z0 + FD_STEP * e)) - np.asarray(f(z0 - FD_STEP * e))) / (2 * FD_STEP)
                   for e in jnp.eye(n)], axis=1)
    A = state_matrix(p)
    np.testing.assert_allclose(A, fd, rtol=FD_RTOL, atol=FD_RTOL * np.abs(fd).max())


def test_the_tension_law_stiffens_and_damps_the_pendulum():
    """The MTAPS rigid prototype: K and B add the pair's full stiffness and damping
    (one line of each pair takes up |u|), so the pendulum's frequency and damping
    rise over the uncontrolled ones, to what the law's gains give on the cable's
    angle: omega^2 = (k_g + K L1) / I and 2 zeta omega = (c + B L1) / I per axis."""
    p = m.preset("prototype", "calm", "mtaps")
    free = modes(m.with_control(p, "none"))
    ours = modes(p)
    b = p.bodies
    L1, L2, m1, m2, g = (float(x) for x in (b.L1, b.L2, b.m1, b.m2, p.g))
    inertia = m1 * L1**2 + m2 * (L1 + L2) ** 2 + m2 * float(b.sbp_length) ** 2 / 12  # the rigid pendulum about O
    w0 = 2 * np.pi * free.frequency_hz.max()
    k_gravity = inertia * w0**2  # the uncontrolled stiffness, lines at their minimum included
    K, B = float(p.taglines.K), float(p.taglines.B)
    w = np.sqrt((k_gravity + K * L1) / inertia)
    i, j = np.argmax(ours.frequency_hz), np.argmax(free.frequency_hz)
    assert ours.frequency_hz[i] == pytest.approx(w / (2 * np.pi), rel=PENDULUM_RTOL)
    decay = free.damping_ratio[j] * w0 + B * L1 / (2 * inertia)
    assert ours.damping_ratio[i] * 2 * np.pi * ours.frequency_hz[i] == pytest.approx(decay, rel=PENDULUM_RTOL)
