"""Ship motion: roll, pitch and heave of the ship frame as functions of time.

Two sources share one interface, `motion(t) -> (x, xd, xdd)`, each a (3,) array of
[roll theta_1x (rad), pitch theta_1y (rad), heave (m)] and its first and second time
derivatives:

- `ShipMotion`: a sum of sinusoids per axis (the paper's sea states and Stewart
  platform programmes);
- `SampledMotion`: a measured record, interpolated by a natural cubic spline so that
  the second derivative (which drives the pendulum) exists and is continuous;
- `TabulatedMotion`: any sea on uniform knots with its exact accelerations
  (`tabulated`), the one layout in which regular, irregular and recorded seas batch
  together (mtaps_jax/sea/states.py).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import ParameterError

AXES = ("roll", "pitch", "heave")


class ShipMotion(eqx.Module):
    """x_a(t) = sum_k amplitude[a, k] sin(2 pi t / period[a, k] + phase[a, k]).

    Axis a is roll (rad), pitch (rad) or heave (m). Unused components have zero
    amplitude; every period must be positive.
    """

    amplitude: Float[Array, "3 n"]  # rad, rad, m
    period: Float[Array, "3 n"]  # s
    phase: Float[Array, "3 n"]  # rad

    def motion(self, t):
        # Component by component (n is static and small): elementwise scalar arithmetic
        # that fuses, rather than reductions over a (3, n) array.
        x, xd, xdd = [], [], []
        for axis in range(3):
            terms = []
            for k in range(self.amplitude.shape[-1]):
                a = self.amplitude[axis, k]
                w = 2.0 * jnp.pi / self.period[axis, k]
                arg = w * t + self.phase[axis, k]
                s, c = jnp.sin(arg), jnp.cos(arg)
                terms.append((a * s, a * w * c, -a * w * w * s))
            x.append(sum(v[0] for v in terms))
            xd.append(sum(v[1] for v in terms))
            xdd.append(sum(v[2] for v in terms))
        return jnp.stack(x), jnp.stack(xd), jnp.stack(xdd)

    def check(self):
        if np.any(np.asarray(self.period) <= 0):
            raise ParameterError(
                f"sea periods must be positive, got {np.asarray(self.period).tolist()} s"
            )


def sinusoids(roll=(), pitch=(), heave=()) -> ShipMotion:
    """Build a `ShipMotion` from per-axis lists of (amplitude, period, phase).

    Angles' amplitudes and phases are in radians, heave's amplitude in metres.
    An empty list is a still axis.
    """
    axes = [list(roll), list(pitch), list(heave)]
    n = max(1, max(len(a) for a in axes))
    amp = np.zeros((3, n))
    per = np.ones((3, n))
    pha = np.zeros((3, n))
    for i, comps in enumerate(axes):
        for k, comp in enumerate(comps):
            a, T, *ph = comp
            amp[i, k], per[i, k], pha[i, k] = a, T, (ph[0] if ph else 0.0)
    return ShipMotion(jnp.asarray(amp), jnp.asarray(per), jnp.asarray(pha))


class SampledMotion(eqx.Module):
    """A sampled record of roll, pitch (rad) and heave (m), as a natural cubic spline.

    Outside the record the motion is held at its end values (zero rates);
    `simulate` refuses runs that leave the record.
    """

    times: Float[Array, " n"]  # s, strictly increasing
    values: Float[Array, "3 n"]  # rad, rad, m
    curvature: Float[Array, "3 n"]  # second derivative at the knots (natural: 0 at the ends)
    uniform: bool = eqx.field(static=True, default=False)  # equally spaced knots: O(1) lookup

    def motion(self, t):
        ts, y, M = self.times, self.values, self.curvature
        inside = (t >= ts[0]) & (t <= ts[-1])
        t = jnp.clip(t, ts[0], ts[-1])
        if self.uniform:  # one multiply instead of a binary search (a loop of kernels on CPU)
            k = jnp.floor((t - ts[0]) * ((ts.shape[0] - 1) / (ts[-1] - ts[0]))).astype(jnp.int32)
        else:
            k = jnp.searchsorted(ts, t, side="right") - 1
        i = jnp.clip(k, 0, ts.shape[0] - 2)
        t0, t1 = ts[i], ts[i + 1]
        h = t1 - t0
        a, b = t1 - t, t - t0
        y0, y1, M0, M1 = y[:, i], y[:, i + 1], M[:, i], M[:, i + 1]
        c0 = y0 / h - M0 * h / 6.0
        c1 = y1 / h - M1 * h / 6.0
        x = (M0 * a**3 + M1 * b**3) / (6.0 * h) + c0 * a + c1 * b
        xd = (-M0 * a**2 + M1 * b**2) / (2.0 * h) - c0 + c1
        xdd = (M0 * a + M1 * b) / h
        return x, jnp.where(inside, xd, 0.0), jnp.where(inside, xdd, 0.0)

    def span(self):
        """(first, last) knot time, s."""
        return self.times[..., 0], self.times[..., -1]

    def check(self):
        if np.any(np.diff(np.asarray(self.times)) <= 0):
            raise ParameterError("sampled ship motion: times must be strictly increasing")


def sampled(times, roll, pitch, heave=None) -> SampledMotion:
    """Natural cubic spline through a record (times in s, roll and pitch in rad, heave in m)."""
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 4:
        raise ParameterError("sampled ship motion needs at least 4 samples in a 1-D time array")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ParameterError("sampled ship motion: times must be finite and strictly increasing")
    heave = np.zeros_like(t) if heave is None else heave
    for name, v in (("roll", roll), ("pitch", pitch), ("heave", heave)):
        if np.shape(v) != t.shape:
            raise ParameterError(f"sampled ship motion: {name} has shape {np.shape(v)}, times {t.shape}; give one value per time")
        if not np.all(np.isfinite(v)):
            raise ParameterError(f"sampled ship motion: {name} has non-finite values")
    y = np.stack([np.asarray(v, dtype=float) for v in (roll, pitch, heave)])
    h = np.diff(t)
    n = t.size
    # Natural cubic spline: tridiagonal system for the interior knot curvatures,
    # solved by the Thomas algorithm (O(n), vectorised over the three axes).
    sub = h[:-1] / 6.0
    diag = (h[:-1] + h[1:]) / 3.0
    sup = h[1:] / 6.0
    rhs = (y[:, 2:] - y[:, 1:-1]) / h[1:] - (y[:, 1:-1] - y[:, :-2]) / h[:-1]
    m = n - 2
    cp = np.zeros(m)
    dp = np.zeros((3, m))
    cp[0], dp[:, 0] = sup[0] / diag[0], rhs[:, 0] / diag[0]
    for k in range(1, m):
        den = diag[k] - sub[k] * cp[k - 1]
        cp[k] = sup[k] / den
        dp[:, k] = (rhs[:, k] - sub[k] * dp[:, k - 1]) / den
    inner = np.zeros((3, m))
    inner[:, -1] = dp[:, -1]
    for k in range(m - 2, -1, -1):
        inner[:, k] = dp[:, k] - cp[k] * inner[:, k + 1]
    M = np.zeros((3, n))
    M[:, 1:-1] = inner
    uniform = bool(np.allclose(h, h[0], rtol=1e-9, atol=0.0))
    return SampledMotion(jnp.asarray(t), jnp.asarray(y), jnp.asarray(M), uniform)



class TabulatedMotion(eqx.Module):
    """Roll, pitch (rad) and heave (m) on uniform knots with their exact first and
    second derivatives there, interpolated by the quintic Hermite polynomial through
    all three at each interval's ends, packed so that one evaluation reads one (2, 9)
    slice.

    The interpolant is twice continuously differentiable, so the acceleration that
    drives the pendulum is continuous, and its third derivative jumps at a knot only
    by O(h^3) of the motion's sixth: an adaptive solver steps across knots as across
    the exact motion (a cubic through values and accelerations alone, whose third
    derivative jumps by O(h), made the solver take twice the steps at 0.1 s knots).
    Its error is about (w h)^6 / 1e4 of a harmonic's amplitude (w rad/s, h s).

    The layout every sea takes in a batch (mtaps_jax/sea/states.py): its arrays' shapes
    depend on the grid alone, not on the sea. Outside the knots the motion is held
    at its end values (zero rates); `simulate` refuses runs that leave them.
    """

    start: Float[Array, ""]  # s, the first knot
    step: Float[Array, ""]  # s, the knots' spacing
    table: Float[Array, "n 9"]  # roll, pitch (rad), heave (m); their rates; their accelerations

    def motion(self, t):
        n = self.table.shape[0]
        u = (t - self.start) / self.step
        inside = (u >= 0) & (u <= n - 1)
        u = jnp.clip(u, 0.0, n - 1.0)
        i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
        rows = jax.lax.dynamic_slice_in_dim(self.table, i, 2, axis=0)
        h = self.step
        s = u - i
        # Axis by axis in scalars, as `ShipMotion` does (elementwise arithmetic).
        x, xd, xdd = [], [], []
        for k in range(3):
            y0, v0, a0 = rows[0, k], h * rows[0, 3 + k], h * h * rows[0, 6 + k]
            y1, v1, a1 = rows[1, k], h * rows[1, 3 + k], h * h * rows[1, 6 + k]
            # p(s) = y0 + v0 s + a0 s^2 / 2 + c3 s^3 + c4 s^4 + c5 s^5, matching y, v, a at s = 1
            c3 = 10.0 * (y1 - y0) - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1
            c4 = -15.0 * (y1 - y0) + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1
            c5 = 6.0 * (y1 - y0) - 3.0 * (v0 + v1) - 0.5 * (a0 - a1)
            x.append(y0 + s * (v0 + s * (0.5 * a0 + s * (c3 + s * (c4 + s * c5)))))
            xd.append((v0 + s * (a0 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))) / h)
            xdd.append((a0 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))) / (h * h))
        out = jnp.stack(x), jnp.where(inside, jnp.stack(xd), 0.0), jnp.where(inside, jnp.stack(xdd), 0.0)
        # Computed once per evaluation: without the barrier XLA (CPU) may fuse the lookup
        # into each of the motion's many consumers, each then reading the table; measured
        # 6.6 against 5.0 us per evaluation of the vector field in one unbatched loop
        # (docs/seas.md, "Cost", for why unbatched rollouts pay for the table at all).
        return jax.lax.optimization_barrier(out)

    def span(self):
        """(first, last) knot time, s."""
        return self.start, self.start + self.step * (self.table.shape[0] - 1)

    def check(self):
        if np.any(np.asarray(self.step) <= 0):
            raise ParameterError("tabulated ship motion: the knots' spacing must be positive")


def tabulated(times, values, rates, accelerations) -> TabulatedMotion:
    """A `TabulatedMotion` through known values, rates and accelerations at uniform
    knots (a sum of harmonics, a record's spline): no spline solve, no end effects.

    **Arguments:** `times` (n,) s, uniform and increasing; `values` (3, n) roll, pitch
    (rad) and heave (m); `rates` (3, n) and `accelerations` (3, n) their first and
    second derivatives (rad/s, m/s; rad/s^2, m/s^2).
    """
    t = np.asarray(times, dtype=float)
    arrays = [np.asarray(v, dtype=float) for v in (values, rates, accelerations)]
    if t.ndim != 1 or t.size < 4 or np.any(np.diff(t) <= 0):
        raise ParameterError("tabulated ship motion needs at least 4 increasing times")
    if not np.allclose(np.diff(t), t[1] - t[0], rtol=1e-9, atol=0.0):
        raise ParameterError("tabulated ship motion needs uniformly spaced times")
    if any(a.shape != (3, t.size) for a in arrays):
        raise ParameterError(f"tabulated ship motion: values, rates and accelerations must have shape (3, {t.size})")
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ParameterError("tabulated ship motion: non-finite values")
    step = (t[-1] - t[0]) / (t.size - 1)
    return TabulatedMotion(jnp.asarray(t[0]), jnp.asarray(step), jnp.asarray(np.concatenate(arrays).T))
