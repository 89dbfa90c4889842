"""Derivatives of losses through the solver: forward mode for a few parameters.

A gain-tuning or identification step needs the derivatives of a loss (or a residual
vector) with respect to a handful of parameters: four gains, nine identification
parameters. Forward mode carries one tangent per parameter alongside a single primal
solve (diffrax's `ForwardMode` adjoint, `SolverConfig(adjoint="forward")`), with no
backward pass and no checkpoints. Measured on the tuner's workload (64 full-scale
scenarios of 120 s, the gradient with respect to K, B, K_i and K_o;
docs/performance.md, "Derivatives"), it cost 4.21x the batch's forward solve against
6.02x for reverse mode, at 3.0x reverse mode's peak memory (32.9 against 11.0 MiB).
Reverse mode
(`SolverConfig(adjoint="recursive")`, the default, with `jax.grad`) is the choice for
many parameters.

Both differentiate the solver's steps, which the controller chose for the state: the
tangents' error is not controlled. Where that matters (the tuner's full-scale runs
with rate-limited winches), `model.simulate.simulate_jacfwd` solves the sensitivity
equations with their own tolerance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def value_and_jacfwd(fn, x, *, has_aux: bool = False):
    """`fn(x)` and its Jacobian with respect to `x` by forward mode, in one call.

    The tangents of the basis vectors are vmapped; the primal is computed once (it does
    not depend on the tangent). `fn`'s solves must use `SolverConfig(adjoint="forward")`
    (diffrax's reverse-mode adjoints do not support forward mode).

    **Arguments:**
    - `fn`: x -> array (or (array, aux) with `has_aux`).
    - `x`: the parameters, an array of any shape.

    **Returns:** `(value, jacobian)` (`((value, aux), jacobian)` with `has_aux`), the
    Jacobian of shape `value.shape + x.shape`: for a scalar loss, its gradient.
    """
    x = jnp.asarray(x)
    basis = jnp.eye(x.size, dtype=x.dtype).reshape((x.size,) + x.shape)

    def one(v):
        if has_aux:
            value, tangent, aux = jax.jvp(fn, (x,), (v,), has_aux=True)
            return (value, aux), tangent
        return jax.jvp(fn, (x,), (v,))

    primal, tangents = jax.vmap(one, out_axes=(None, 0))(basis)
    jac = jnp.moveaxis(tangents, 0, -1).reshape(tangents.shape[1:] + x.shape)
    return primal, jac
