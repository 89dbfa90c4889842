"""The linearised closed loop in an irregular sea: transfer functions from the wave
elevation to the lines' and operators' demands, the hoist cable's tension and the
swing angles; their response spectra and spectral moments; and the probability that
a constraint is exceeded during an exposure (Rice's formula, docs/operability.md).

The model is linearised at its equilibrium in calm water with its own control
(`analysis.linear`), with the ship's motion as an input: roll, pitch (rad) and heave
(m) and their first and second derivatives enter the vector field, which is linear in
them to first order, so that

    dz/dt = A z + B0 x + B1 x' + B2 x'',    w = C z + D0 x + D1 x' + D2 x'',

with x the ship's motion and w the outputs (`OUTPUTS`). In a harmonic sea
x = RAO(omega, heading) zeta e^{i omega t}, so each output's response to a unit wave
amplitude is

    H_w(omega) = [C (i omega I - A)^-1 (B0 + i omega B1 - omega^2 B2)
                  + D0 + i omega D1 - omega^2 D2] RAO(omega, heading),

its spectrum S_w = |H_w|^2 S_zeta, and its moments m_n = int omega^n S_w d omega over
the band the sea's realisations cover (`sea.waves.BAND` times the peak frequency).

**What is linear and what is not.** A line's command is F_s - delta plus the ramp of
its demand (`model.control.tagline_demands`): the demand is a linear function of the
state, and so a Gaussian process in a linear sea, while the command is a rectified
one. A command exceeds a level above the line's minimum exactly when the demand
does, so the exceedance statistics are those of the demand, not of the command
(whose own moments under Rice's formula are wrong by orders of magnitude). The
operators' commands are taut plus the ramp of their pull
(`model.control.operator_demands`) in the same way. The linearisation holds while the
lines stay inside their band (the law is linear there: one line of each opposed pair
takes up |u|) and the angles small; a run that saturates its lines is outside it, and
the time-domain check (`counted_upcrossings` on simulated batches) says how far.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import gammaincinv

from .._errors import ParameterError
from .._xla import jit
from ..model.control import operator_demands, tagline_demands
from ..model.dynamics import evaluate, fixed, vector_field
from ..model.params import Params, set_param
from ..model.simulate import _rigid_field, rigid_full_state
from ..sea.waves import BAND

OUTPUTS = ("line_F", "line_N", "line_S", "line_K", "operator_in", "operator_out", "cable_tension",
           "theta1", "psi1", "theta2", "psi2")
"""The outputs (`Response` rows): each line's demand above its minimum before the ramp
(N), each operator's pull above taut before the ramp (N), the hoist cable's tension
(N) and the four swing angles (rad)."""
LINES, OPERATORS, CABLE, ANGLES = slice(0, 4), slice(4, 6), 6, slice(7, 11)
GRID_POINTS = 65_536
"""Frequencies of the moments' quadrature, geometric over the band: a relative
spacing of 3.5e-5, so that the uncontrolled pendulum's resonance (damping ratio about
6e-4, half-power width 1.2e-3 of its frequency) spans 30 of them."""


class _Held(eqx.Module):
    """A ship motion held at given values: roll, pitch, heave and their first and
    second derivatives, the linearisation's input."""

    x: jnp.ndarray
    xd: jnp.ndarray
    xdd: jnp.ndarray

    def motion(self, t):
        return self.x, self.xd, self.xdd


def _full_state(params: Params, z):
    """The model's state of a linearisation's (the rigid clamp's own four expanded)."""
    return rigid_full_state(z) if params.rigid_clamp else z


def _functions(params: Params):
    """(field, outputs, z0): the vector field and the outputs as functions of the state
    z and the ship's motion u = (x, x', x'') (9,), and the rest state."""
    zero3 = jnp.zeros(3, dtype=params.bodies.m1.dtype)
    base = dataclasses.replace(params, sea=_Held(zero3, zero3, zero3))
    fx = fixed(base)

    def at(u):
        return dataclasses.replace(base, sea=_Held(u[0:3], u[3:6], u[6:9]))

    def field(z, u):
        if params.rigid_clamp:
            return _rigid_field(0.0, z, (at(u), fx))
        return vector_field(0.0, z, (at(u), fx))

    def outputs(z, u):
        p = at(u)
        y = _full_state(params, z)
        ev = evaluate(0.0, y, p, fx)
        q, qd = [y[i] for i in range(4)], [y[4 + i] for i in range(4)]
        lines = tagline_demands(p.taglines, [fx.outlets[i] for i in range(4)], ev.aspd, q, qd)
        ops = operator_demands(p.operators, qd, p.bodies.m2, p.g)
        return jnp.stack([*lines, *ops, ev.cable_tension, *q])

    n = 4 if params.rigid_clamp else 8
    return field, outputs, jnp.zeros(n, dtype=params.bodies.m1.dtype)


def _tension_functions(params: Params):
    """The vector field and the outputs as functions of the state z and the lines'
    applied tensions T (4,) N: the model with the tensions as the winches' state
    (any positive lag), whose accelerations take T as given."""
    zero3 = jnp.zeros(3, dtype=params.bodies.m1.dtype)
    p = dataclasses.replace(set_param(params, "winch_tau", 1.0), sea=_Held(zero3, zero3, zero3))
    fx = fixed(p)

    def state(z, T):
        return jnp.concatenate([_full_state(params, z), T])

    def field(z, T):
        dy = vector_field(0.0, state(z, T), (p, fx))
        return jnp.stack([dy[0], dy[1], dy[4], dy[5]]) if params.rigid_clamp else dy[:8]

    def cable(z, T):
        return evaluate(0.0, state(z, T), p, fx).cable_tension

    return field, cable


def _matrices(params: Params):
    field, outputs, z0 = _functions(params)
    u0 = jnp.zeros(9, dtype=z0.dtype)
    A, B = jax.jacfwd(field, argnums=(0, 1))(z0, u0)
    C, D = jax.jacfwd(outputs, argnums=(0, 1))(z0, u0)
    t_field, t_cable = _tension_functions(params)
    T0 = params.taglines.enabled * params.taglines.band[0]  # the lines at their minimum
    G = jax.jacfwd(t_field, argnums=1)(z0, T0)
    g = jax.jacfwd(t_cable, argnums=1)(z0, T0)
    return A, B, C, D, G, g, field(z0, u0), outputs(z0, u0)


_matrices_jit = jit(_matrices)


@dataclasses.dataclass(frozen=True)
class LinearLoop:
    """The closed loop linearised at its calm-water equilibrium (module docstring):
    `A` (n, n), `B` (n, 9) on (x, x', x''), `C` (11, n), `D` (11, 9), and `mean` (11,),
    the outputs at the equilibrium (the lines' static demand, the cable's static
    tension), in SI units.

    The exact law raises a line by the positive part of its demand d, d / 2 + |d| / 2:
    the linearisation at rest (the ramp's derivative 1/2 at its kink) holds the linear
    half, which the opposed line's cancels in the pair's net pull along the sway, and
    `rectified` the response to the other, whose mean E|d| / 2 shifts the equilibrium
    and the cable's tension in a sea (`moments`)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    mean: np.ndarray
    rectified: np.ndarray
    """(11, 4): the outputs' static response to a raise of each line's tension (N/N),
    through the equilibrium and directly (the cable's tension): what the lines' rectified
    parts |d| / 2 add to the outputs' means (`moments`)."""

    def response(self, omega) -> np.ndarray:
        """(11, 3, m) complex: each output's response to a unit harmonic roll, pitch
        (rad) and heave (m) at `omega` (m,) rad/s."""
        w = np.asarray(omega, dtype=float)
        n = self.A.shape[0]
        s = 1j * w
        Bw = self.B[None, :, 0:3] + s[:, None, None] * self.B[None, :, 3:6] + (s**2)[:, None, None] * self.B[None, :, 6:9]
        Dw = self.D[None, :, 0:3] + s[:, None, None] * self.D[None, :, 3:6] + (s**2)[:, None, None] * self.D[None, :, 6:9]
        Z = np.linalg.solve(s[:, None, None] * np.eye(n)[None] - self.A[None], Bw)  # (m, n, 3)
        H = self.C[None] @ Z + Dw  # (m, 11, 3)
        return np.moveaxis(H, 0, -1)


def linearise(params: Params) -> LinearLoop:
    """The closed loop of `params` (concrete; its sea is ignored) linearised at its
    calm-water equilibrium: rest shifted by the lines' static pull, one Newton step
    z_eq = -A^-1 f(rest) (the field is linear there to within its curvature over a
    fraction of a degree)."""
    if params.winch_lag:
        raise ParameterError("spectral statistics take the ideal winch (winch_tau = 0); the winch's lag is a "
                             "state of its own per line, not yet in the linear loop")
    A, B, C, D, G, g, f0, w0 = (np.asarray(a, dtype=float) for a in _matrices_jit(params))
    z_eq = -np.linalg.solve(A, f0)
    rectified = -C @ np.linalg.solve(A, G)
    rectified[CABLE] += g
    return LinearLoop(A, B, C, D, w0 + C @ z_eq, rectified)


@dataclasses.dataclass(frozen=True)
class Moments:
    """Spectral moments of the outputs (`OUTPUTS`): `m0` (variance), `m2`, `m4`, each
    (11,) in SI units (N^2, N^2/s^2, ...), and `mean` (11,), in a sea state."""

    mean: np.ndarray
    m0: np.ndarray
    m2: np.ndarray
    m4: np.ndarray
    skewness: np.ndarray | None = None
    """(11,) or None (Gaussian): the outputs' skewness, for the four-moment (Hermite)
    model of their crossings (`hermite_level`); a linear loop's outputs have none."""
    excess_kurtosis: np.ndarray | None = None
    """(11,) or None (Gaussian): the outputs' kurtosis less 3."""

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.m0)

    @property
    def gaussian(self) -> bool:
        return self.skewness is None and self.excess_kurtosis is None

    def standard_level(self, level, *, down: bool = False) -> np.ndarray:
        """The Gaussian level u that `level` (per output, SI) maps to: (a - mean) / std
        for a Gaussian output (below the mean for `down`, as a positive u above it),
        through the Hermite model's inverse otherwise (`hermite_level`)."""
        a = np.asarray(level, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(self.m0 > 0, ((self.mean - a) if down else (a - self.mean)) / np.sqrt(self.m0), np.inf)
        if self.gaussian:
            return z
        skew = np.zeros_like(self.m0) if self.skewness is None else np.asarray(self.skewness, dtype=float)
        kurt = np.zeros_like(self.m0) if self.excess_kurtosis is None else np.asarray(self.excess_kurtosis, dtype=float)
        return hermite_level(z, -skew if down else skew, kurt)

    @property
    def zero_upcrossing_rate(self) -> np.ndarray:
        """1/s: (1 / 2 pi) sqrt(m2 / m0), the mean-level upcrossings a second."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.m0 > 0, np.sqrt(self.m2 / self.m0) / (2.0 * math.pi), 0.0)

    @property
    def bandwidth(self) -> np.ndarray:
        """Cartwright and Longuet-Higgins' spectral width sqrt(1 - m2^2 / (m0 m4)): 0
        for a narrow-band process, 1 for white noise."""
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(self.m0 * self.m4 > 0, self.m2**2 / (self.m0 * self.m4), 1.0)
        return np.sqrt(np.clip(1.0 - r, 0.0, 1.0))


def frequency_grid(spectrum, points: int = GRID_POINTS) -> np.ndarray:
    """rad/s, the moments' quadrature grid: geometric over `BAND` times the peak
    frequency, the band the sea's realisations cover."""
    wp = spectrum.peak_frequency
    return np.geomspace(BAND[0] * wp, BAND[1] * wp, points)


def mean_absolute(mean, std):
    """E|X| of a Gaussian X with `mean` and `std` (elementwise)."""
    mean, std = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(std > 0, mean / std, np.sign(mean) * np.inf)
    folded = std * math.sqrt(2.0 / math.pi) * np.exp(-0.5 * r**2) + mean * np.vectorize(math.erf)(r / math.sqrt(2.0))
    return np.where(std > 0, folded, np.abs(mean))


RECTIFIED_ITERATIONS = 20
RECTIFIED_TOL = 1e-12
"""The means' fixed point (the rectified parts depend on the demands' means): a
contraction by the lines' static compliance, converged in a few iterations."""


def moments(loop: LinearLoop, sea, points: int = GRID_POINTS) -> Moments:
    """The outputs' spectral moments in an irregular sea (`sea.states.Irregular`: its
    spectrum, heading and RAO), by the trapezoidal rule on `frequency_grid`, and their
    means: the equilibrium's, shifted by the lines' rectified halves E|d| / 2 in the
    sea (`LinearLoop`), a fixed point in the demands' means. The fluctuation of |d| is
    left out of the moments: it changes no demand to first order (the pair's net pull
    is linear in it) but adds a non-Gaussian, double-frequency part to the cable's
    tension (tests/test_spectral.py measures what it leaves out)."""
    omega = frequency_grid(sea.spectrum, points)
    rao = sea.rao(omega, sea.heading)  # (3, m)
    H = np.einsum("kam,am->km", loop.response(omega), rao)  # (11, m)
    S = np.abs(H) ** 2 * sea.spectrum(omega)[None, :]
    m = [np.trapezoid(omega**n * S, omega, axis=1) for n in (0, 2, 4)]
    return Moments(_mean_in_sea(loop, np.sqrt(m[0][LINES])), *m)


def _mean_in_sea(loop: LinearLoop, std_lines) -> np.ndarray:
    """The outputs' means in a sea whose line demands have standard deviations
    `std_lines` (4,): the equilibrium's shifted by the rectified halves, a fixed point
    in the demands' means (`moments`)."""
    mean = loop.mean
    for _ in range(RECTIFIED_ITERATIONS):
        new = loop.mean + loop.rectified @ (0.5 * mean_absolute(mean[LINES], std_lines))
        done = np.max(np.abs(new - mean)) <= RECTIFIED_TOL * max(1.0, float(np.max(np.abs(new))))
        mean = new
        if done:
            break
    return mean


def scaled(loop: LinearLoop, moments: Moments, factor: float) -> Moments:
    """The moments of the same sea with its wave heights times `factor` (Hs, and every
    harmonic, scale together): the linear loop's variances times factor^2, the means
    recomputed (`moments`). One response serves every height of a sea."""
    m = [factor**2 * np.asarray(x) for x in (moments.m0, moments.m2, moments.m4)]
    return Moments(_mean_in_sea(loop, np.sqrt(m[0][LINES])), *m)


HERMITE_MAX_EXCESS_KURTOSIS = 12.0
"""The Hermite model's range of excess kurtosis (Winterstein 1988 fits it to about
12); beyond it the kurtosis is clipped there and the estimate is an extrapolation."""


def hermite_coefficients(skewness, excess_kurtosis):
    """(h3, h4, kappa) of Winterstein's (1988) Hermite model of a non-Gaussian process
    X = mean + std kappa [U + h3 (U^2 - 1) + h4 (U^3 - 3 U)] of a standard Gaussian U:
    h4 = (sqrt(1 + 1.5 a4) - 1) / 18, h3 = a3 / (6 (1 + 6 h4)), kappa = (1 + 2 h3^2
    + 6 h4^2)^-1/2, for skewness a3 and excess kurtosis a4 (clipped to
    [0, `HERMITE_MAX_EXCESS_KURTOSIS`]). A process lighter-tailed than a Gaussian
    (a4 < 0) is taken with h4 = 0: its tails cross less than a Gaussian's, and the
    skewness alone is kept."""
    xp = array_namespace(skewness, excess_kurtosis)
    a3 = xp.asarray(skewness, dtype=float)
    a4 = xp.clip(xp.asarray(excess_kurtosis, dtype=float), 0.0, HERMITE_MAX_EXCESS_KURTOSIS)
    h4 = (xp.sqrt(1.0 + 1.5 * a4) - 1.0) / 18.0
    h3 = a3 / (6.0 * (1.0 + 6.0 * h4))
    return h3, h4, 1.0 / xp.sqrt(1.0 + 2.0 * h3**2 + 6.0 * h4**2)


def array_namespace(*xs):
    """jax.numpy where any of `xs` is a JAX array (traced or not), else NumPy: the
    crossing levels serve the host's statistics and the tuner's traced constraints."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


def hermite_level_for_rate(mean, m0, m2, skewness, excess_kurtosis, rate, *, down: bool = False):
    """The level an output crosses at `rate` (1/s; upward, or downward with `down`):
    Rice's formula inverted on the Gaussian level, u = sqrt(2 ln(nu0 / rate)), mapped
    through the Hermite model (`hermite_coefficients`; zero skewness and kurtosis:
    mean +- std u). Where nu0 <= rate, the mean. NumPy or JAX arrays (differentiable:
    the tuner's statistical constraints, `tuning.measures`)."""
    xp = array_namespace(mean, m0, m2, skewness, excess_kurtosis)

    def sqrt(x):  # with a finite derivative at 0 (an output without variance)
        return xp.where(x > 0, xp.sqrt(xp.where(x > 0, x, 1.0)), 0.0)

    nu0 = sqrt(m2 / xp.where(m0 > 0, m0, 1.0)) / (2.0 * math.pi)
    u = sqrt(2.0 * xp.log(xp.maximum(nu0 / rate, 1.0)))
    h3, h4, kappa = hermite_coefficients(-skewness if down else skewness, excess_kurtosis)
    g = xp.where(u > 0, kappa * (u + h3 * (u**2 - 1.0) + h4 * (u**3 - 3.0 * u)), 0.0)
    std = sqrt(m0)
    return mean - std * g if down else mean + std * g


HERMITE_BRACKET = 12.0
"""The Gaussian levels the Hermite inverse searches, [-12, 12]: a probability of 1e-32,
beyond any exposure's."""


def hermite_level(z, skewness, excess_kurtosis) -> np.ndarray:
    """The standard Gaussian level u that the standardised level z = (a - mean) / std
    of the Hermite model (`hermite_coefficients`) maps to, by bisection on the model's
    branch that holds the upper tail (60 halvings within `HERMITE_BRACKET`): its
    upcrossing rate is nu0 exp(-u^2 / 2), Rice's formula on u (Winterstein 1988). A
    level above what that branch reaches (a negative skewness without kurtosis bounds
    the process) gives u = inf, never crossed; one below its start, the start's u.
    Zero skewness and kurtosis give u = z."""
    z = np.asarray(z, dtype=float)
    h3, h4, kappa = (np.broadcast_to(c, z.shape) for c in hermite_coefficients(skewness, excess_kurtosis))
    if not (np.any(h3) or np.any(h4)):
        return z

    def g(u):
        return kappa * (u + h3 * (u**2 - 1.0) + h4 * (u**3 - 3.0 * u))

    # The branch that holds the upper tail: above the upper root of g'(u) =
    # 3 h4 u^2 + 2 h3 u + 1 - 3 h4 where it has roots; for h4 = 0, above -1 / (2 h3)
    # (h3 > 0) or below it (h3 < 0).
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = 4.0 * h3**2 - 12.0 * h4 * (1.0 - 3.0 * h4)
        upper = (-2.0 * h3 + np.sqrt(np.maximum(disc, 0.0))) / (6.0 * np.where(h4 > 0, h4, 1.0))
        vertex = -1.0 / (2.0 * np.where(h3 != 0, h3, 1.0))
    lo = np.where((h4 > 0) & (disc > 0), upper, np.where((h4 == 0) & (h3 > 0), vertex, -HERMITE_BRACKET))
    hi = np.where((h4 == 0) & (h3 < 0), vertex, HERMITE_BRACKET)
    lo, hi = np.clip(lo, -HERMITE_BRACKET, HERMITE_BRACKET), np.clip(hi, -HERMITE_BRACKET, HERMITE_BRACKET)
    finite = np.isfinite(z)
    target = np.where(finite, z, 0.0)
    beyond = g(hi) < target  # a level the model's branch never reaches: never crossed
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        above = g(mid) > target
        hi, lo = np.where(above, mid, hi), np.where(above, lo, mid)
    u = np.where(finite, np.where(beyond, np.inf, 0.5 * (lo + hi)), z)
    return np.where((h3 == 0) & (h4 == 0), z, u)


def upcrossing_rate(moments: Moments, level, *, down: bool = False) -> np.ndarray:
    """1/s, Rice's rate of the outputs' upcrossings of `level` (per output, SI units),
    or of their downcrossings with `down`: nu(a) = nu0 exp(-(a - mean)^2 / (2 m0)) for
    a stationary Gaussian process (nu0 `Moments.zero_upcrossing_rate`), and
    nu0 exp(-u(a)^2 / 2) through the Hermite model where the moments carry a skewness
    or kurtosis (`Moments.standard_level`). An output without variance crosses
    nothing."""
    u = moments.standard_level(level, down=down)
    with np.errstate(over="ignore", invalid="ignore"):
        rate = moments.zero_upcrossing_rate * np.exp(-0.5 * u**2)
    return np.where(moments.m0 > 0, rate, 0.0)


def exceedance_probability(rate, exposure_s: float) -> np.ndarray:
    """The probability of at least one crossing during `exposure_s` (s) at `rate`
    (1/s), crossings taken as a Poisson process: 1 - exp(-rate T). For a narrow-band
    response the crossings come in groups (one wave group's peaks), so this
    over-estimates the probability of the first one: on the safe side."""
    return -np.expm1(-np.asarray(rate, dtype=float) * exposure_s)


def level_for_probability(moments: Moments, probability: float, exposure_s: float, *, down: bool = False):
    """The level (per output) crossed with `probability` during `exposure_s`: Rice's
    formula inverted, a = mean +- sqrt(2 m0 ln(nu0 T / -ln(1 - p))) for a Gaussian
    output, through the Hermite model where the moments carry a skewness or kurtosis
    (`hermite_level_for_rate`). Where nu0 T is below that, the mean itself (the output
    need never cross beyond it)."""
    target = -math.log1p(-probability) / exposure_s  # the rate that gives `probability`
    zero = np.zeros_like(np.asarray(moments.m0, dtype=float))
    skew = zero if moments.skewness is None else np.asarray(moments.skewness, dtype=float)
    kurt = zero if moments.excess_kurtosis is None else np.asarray(moments.excess_kurtosis, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return hermite_level_for_rate(np.asarray(moments.mean, dtype=float), np.asarray(moments.m0, dtype=float),
                                      np.asarray(moments.m2, dtype=float), skew, kurt, target, down=down)


def counted_upcrossings(series, level, *, down: bool = False) -> np.ndarray:
    """The upcrossings (or downcrossings) of `level` in sampled series (..., n), per
    series: samples at or below the level followed by one above it."""
    x = np.asarray(series, dtype=float)
    a = np.asarray(level, dtype=float)[..., None]
    if down:
        x, a = -x, -a
    return np.sum((x[..., :-1] <= a) & (x[..., 1:] > a), axis=-1)


def crossing_interval(count: int, duration_s: float, confidence: float = 0.95) -> tuple[float, float]:
    """1/s, the exact (Garwood) interval of a Poisson rate from `count` events in
    `duration_s`."""
    alpha = 1.0 - confidence  # chi2.ppf(q, 2k) / 2 is the gamma(k) quantile
    lo = 0.0 if count == 0 else float(gammaincinv(count, alpha / 2))
    hi = float(gammaincinv(count + 1, 1 - alpha / 2))
    return lo / duration_s, hi / duration_s
