"""The model linearised at rest in calm water: its modes, natural frequencies and
damping ratios.

The time scales that sampling and fitting must resolve come from here: the metrics'
internal sampling rate (`analysis.metrics.metric_rate`) and the fastest mode a fit window must
span. The linearisation is taken at rest (all angles and rates zero, no ship motion)
with the parameters' own control, so the tension law's K and B and the operators'
gains enter as the stiffness and damping they add about rest; the exact law is
linear there (one line of each opposed pair takes up |u|), so the exact and smooth
laws give the same modes up to the smooth law's `sharpness`. Rest is the equilibrium
without control; with the lines at their minimum their net pull (and the operators'
taut pull) shifts the equilibrium by a fraction of a degree (accelerations of 0.01
to 0.2 rad/s^2 at rest), which moves the frequencies by far less than the metrics'
sampling needs to know them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._xla import jit
from ..model.dynamics import fixed, vector_field
from ..model.params import Params
from ..model.simulate import _rigid_field
from ..sea.motion import sinusoids


@dataclasses.dataclass(frozen=True)
class Modes:
    """Eigenvalues of the linearised system, one entry per eigenvalue (conjugate pairs
    appear twice), sorted by natural frequency. For an underdamped pair
    lambda = -zeta w +- i w sqrt(1 - zeta^2); a real eigenvalue has zeta = 1 and
    w = |lambda| (its rate)."""

    eigenvalues: np.ndarray  # (n,) complex, 1/s
    frequency_hz: np.ndarray  # (n,) Hz, |lambda| / (2 pi), undamped natural frequency
    damping_ratio: np.ndarray  # (n,) -Re(lambda) / |lambda|

    @property
    def fastest_hz(self) -> float:
        """Hz, the largest natural frequency of an oscillating mode (a complex pair):
        what a sampling must resolve. A real eigenvalue is a decay, not an oscillation,
        and a large damping would otherwise ask for samples that follow nothing."""
        osc = np.abs(np.imag(self.eigenvalues)) > 0
        return float(self.frequency_hz[osc].max()) if np.any(osc) else 0.0


def _field_at_rest(p):
    """(f, z0): the vector field at t = 0 in calm water as a function of the state
    alone, and the rest state."""
    p = dataclasses.replace(p, sea=sinusoids())
    fx = fixed(p)
    if p.rigid_clamp:
        return (lambda z: _rigid_field(0.0, z, (p, fx))), jnp.zeros(4, dtype=p.bodies.m1.dtype)
    return (lambda y: vector_field(0.0, y, (p, fx))), jnp.zeros(8, dtype=p.bodies.m1.dtype)


def _jacobian(p):
    f, z0 = _field_at_rest(p)
    return jax.jacfwd(f)(z0)


_jacobian_jit = jit(_jacobian)
_jacobians_jit = jit(lambda batch: jax.lax.map(_jacobian, batch))
"""Compiled Jacobians, one set or a batch looped inside the compiled call: about 2 s
to compile (once per process and batch size, or never with the persistent cache),
then well under a millisecond a set. Op-by-op a set takes about 3 s on a first call;
vmapped, the batch compiles in three times as long."""


def state_matrix(params: Params) -> np.ndarray:
    """A = d(dy/dt)/dy at rest in calm water (8 x 8; 4 x 4 for the rigid clamp, on
    theta, psi and their rates); a stacked batch of parameters gives (batch, n, n).
    `params` must be concrete."""
    params = dataclasses.replace(params, sea=None)  # one compiled Jacobian for any sea
    batch = np.shape(params.bodies.m1)
    if not batch:
        return np.asarray(_jacobian_jit(params))
    if len(batch) != 1:
        raise ParameterError(f"state_matrix takes one parameter set or a 1-D batch, got batch shape {batch}")
    return np.asarray(_jacobians_jit(params))


def _modes(A) -> Modes:
    lam = np.linalg.eigvals(A)
    w = np.abs(lam)
    order = np.argsort(w, kind="stable")
    lam, w = lam[order], w[order]
    zeta = np.where(w > 0, -lam.real / np.where(w > 0, w, 1.0), 1.0)
    return Modes(eigenvalues=lam, frequency_hz=w / (2 * np.pi), damping_ratio=zeta)


def modes(params: Params) -> Modes | list[Modes]:
    """The linearised model's modes at rest in calm water (see the module's text); a
    list of them for a stacked batch."""
    A = state_matrix(params)
    return _modes(A) if A.ndim == 2 else [_modes(a) for a in A]


def fastest_mode_hz(params: Params) -> float:
    """Hz, the fastest natural frequency of one parameter set, or the largest over a
    stacked 1-D batch (each distinct element linearised on its own)."""
    if not np.shape(params.bodies.m1):
        one = modes(params)
        assert isinstance(one, Modes)  # an unbatched set: one state matrix
        return one.fastest_hz
    params = dataclasses.replace(params, sea=None)  # the sea moves no mode
    leaves = jax.tree_util.tree_leaves(params)
    n = np.shape(params.bodies.m1)[0]
    flat = np.concatenate([np.asarray(x).reshape(n, -1) for x in leaves], axis=1)
    _, first = np.unique(flat, axis=0, return_index=True)  # a grid repeats many sets
    distinct = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[np.sort(first)], params)
    return max(_modes(a).fastest_hz for a in state_matrix(distinct))
