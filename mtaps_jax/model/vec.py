"""Three-vectors as tuples of scalars.

The vector field works component by component on scalars (or, under `vmap`, on
batch-shaped arrays) rather than on small stacked arrays: every operation stays
elementwise, with no concatenations or reductions between them, so XLA fuses the
whole right-hand side into a few kernels. On the CPU this is what sets the cost of a
solver step (docs/performance.md).
"""

from __future__ import annotations

import jax.numpy as jnp


def of(a):
    """An array of shape (3,) (or (3, ...)) as a tuple of its components."""
    return (a[0], a[1], a[2])


def array(v):
    """A tuple of components as an array of shape (3,) (or (3, ...))."""
    return jnp.stack(v)


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def total(vs):
    """Sum of a sequence of vectors."""
    out = vs[0]
    for v in vs[1:]:
        out = add(out, v)
    return out
