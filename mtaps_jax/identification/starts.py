"""Starts from the data: what the records show before any least squares.

A fit of a swing record from a rough start can settle in a wrong minimum: a cable
length 30 % off puts the model's swing whole cycles out of phase within a minute. The
records themselves say much of what the start needs, and three estimates read it:

- **Free-response frequencies** (`spectral_peaks`): each swing angle's periodogram,
  after the forced response at the platform's frequencies (and their harmonics) is
  regressed out, keeps its significant peaks: the rig's own modes, excited by the
  release or by the start of the programme.
- **Parameters from frequencies** (`spectral_start`): the free parameters that move
  the modes of the model linearised at rest (`analysis.linear`; the cable length and the
  joint's stiffness for an uncontrolled rig, the tension law's K under the MTAPS) are
  searched on a log grid, then a finer one, for the model whose damped frequencies
  match the peaks best (a robust, capped distance in log frequency).
- **Initial state** (`initial_state`): each angle and its rate from a linear
  regression over the first window (two periods of the fastest peak): a cubic for
  the slow motion and a sinusoid at each peak the window holds half a period of; a
  rate whose test against zero (Bonferroni-corrected over the record's rates) does
  not reject is taken as zero (a release from rest).

`scatter` draws the multi-start's other points about a start, within each
parameter's plausible range. Frequencies are in Hz, angles in rad.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
from scipy import stats

from .._xla import jit
from ..analysis.linear import _jacobian
from ..model.params import set_param

PAD = 8
"""Zero padding of the periodograms (x the record's length): bins an eighth of the
record's resolution, so that the three-point interpolation of a peak is exact to far
below the 1 % a start needs."""
SIGNIFICANCE = 100.0
"""A peak counts when its power exceeds this many times the periodogram's median (the
noise floor: most bins of a 100 Hz record hold noise alone). A noise bin is
chi-square with two degrees of freedom; exceeding 100 x its median has probability
~1e-30."""
MIN_CYCLES = 3.0
"""A peak needs this many periods within the record (lower ones are trends)."""
EXCLUDE_RELATIVE = 0.15
"""Peaks within 15 % of an excitation frequency or its 2nd and 3rd harmonics are the
forced response, not a mode."""
HARMONICS = 3
COMBINATION = 0.03
SEPARATION_RELATIVE = 0.2
"""A peak within 20 % of a stronger one is the same mode seen again: noise ripples a
damped mode's broad skirt into local maxima, and the window's ripple splits it. Modes
closer than that are not told apart (the model's nearly degenerate in-plane and
out-of-plane pairs need not be)."""
LEAKAGE_MARGIN = 10.0
"""A peak must exceed a stronger one's leakage, `LEAKAGE_MARGIN` x P / (pi d)^2 at d
bins of the record's resolution from it: the envelope of a sinusoid cut at the
record's start (a release is cut there; the taper only softens the end)."""
PEAKS_PER_CHANNEL = 3
MIN_PEAK_SAMPLES = 28
"""A channel shorter than this has no peaks worth reading."""
EXCITATION_POWER = 1e-3
"""Platform peaks above this share of the platform's largest (and `SIGNIFICANCE` times
its noise floor) are its excitation frequencies."""
EXCITATION_LINES = 4
"""At most the four strongest per platform channel: a programme's or a sea's dominant
lines (an irregular sea's are a band, which the exclusions cannot follow anyway);
their harmonics and pairwise sums and differences are regressed out, at most ~70
sinusoids for two channels."""
CAP = math.log(1.15)
"""The distance of a peak to the nearest model mode (log frequency) counts up to 15 %:
a peak that no mode explains (a nonlinear combination, the SBP's own bending) costs
the same at every candidate instead of steering the search."""
SENSITIVITY = 0.05
"""A free parameter is set from the peaks when d log f / d log p of the mode nearest
some peak exceeds this (a 10 % change of it moves that frequency by 0.5 %)."""
GRID_SPAN = 4.0
"""The coarse grid spans the start / 4 to the start x 4 (clipped to the plausible
range)."""
GRID_POINTS = {1: 65, 2: 25, 3: 11}
"""Coarse grid points per dimension for one, two and three spectral parameters (65,
625 and 1,331 linearisations per record): 4 %, 12 % and 32 % spacing over a factor of
16; `REFINE_POINTS` then refine about the best one."""
REFINE_POINTS = {1: 21, 2: 9, 3: 5}
REFINEMENTS = 3
"""Each refinement spans one step of the last grid each way: the spacing shrinks by
10, 4 and 2 per refinement for one, two and three parameters."""
MAX_SPECTRAL = 3
"""At most this many parameters (the most sensitive) are set from the spectra."""
INITIAL_PERIODS = 2.0
"""The initial state's regression spans two periods of the fastest peak (the first
window of the fit's continuation), at least `INITIAL_SAMPLES` samples: a window that
holds a lightly damped joint mode whole, where a quadratic over a quarter of its
period read a 7.6 deg/s rate into a release from rest."""
INITIAL_SAMPLES = 20
"""The shortest window (samples), and the window where no peak is seen: 0.2 s at
100 Hz, 16 residual degrees of freedom for the cubic."""
POLY_DEGREE = 3
"""The slow motion in the window (modes with less than `MODE_CYCLES` periods in it) is
a cubic in time: a mode of wT <= pi is followed to ~3 % of its amplitude by the best
cubic (Chebyshev's bound), 0.03 deg for a 1 deg swing, under a 0.05 deg noise; the
cable's 0.4 Hz swing over a 0.5 s window to 0.01 %."""
MODE_CYCLES = 0.5
"""A peak whose frequency times the window exceeds this (half a period or more in
the window) gets a sinusoid (cos, sin, and both times t) of its own in the
regression."""
RATE_ALPHA = 0.01
"""Family-wise level of the rate tests of one record: each of its m rates is tested
at RATE_ALPHA / m (Bonferroni), two-sided, on Student's t, so that a release from rest
keeps every rate zero but once in a hundred records."""


@dataclasses.dataclass(frozen=True)
class InitialEstimate:
    """One angle's initial value and rate from the first window (`initial_state`).
    Angles in rad, rates in rad/s."""

    angle: float
    rate: float
    """The rate taken: the estimate where its test rejects zero, else 0."""
    angle_se: float
    rate_se: float
    rate_estimate: float
    """The regression's rate, kept or not."""
    t_value: float
    """rate_estimate / rate_se."""
    threshold: float
    """|t| above which the rate is kept (the Bonferroni-corrected quantile)."""
    samples: int
    modes_hz: tuple[float, ...]
    """The peaks given a sinusoid in the regression."""

    @property
    def rate_kept(self) -> bool:
        return self.rate != 0.0

    def to_json(self) -> dict:
        """The estimate in deg and deg/s, for a fit's report."""
        return {"angle_deg": math.degrees(self.angle), "angle_se_deg": math.degrees(self.angle_se),
                "rate_estimate_deg_s": math.degrees(self.rate_estimate), "rate_se_deg_s": math.degrees(self.rate_se),
                "rate_t": self.t_value, "rate_threshold": self.threshold,
                "rate_deg_s": math.degrees(self.rate),
                "rate_decision": ("kept: the test rejects zero" if self.rate_kept
                                  else "zero: the test does not reject a release from rest"),
                "window_samples": self.samples, "modes_hz": list(self.modes_hz)}


@dataclasses.dataclass(frozen=True)
class Peak:
    """A spectral peak: frequency (Hz), power relative to the noise floor, channel."""

    frequency_hz: float
    snr: float
    channel: str


def _periodogram(t, y, window):
    n = y.size
    dt = float(np.median(np.diff(t)))
    nfft = 1 << int(math.ceil(math.log2(PAD * n)))
    P = np.abs(np.fft.rfft(y * window, nfft)) ** 2
    return np.fft.rfftfreq(nfft, dt), P


def _refine(f, P, i):
    """Gaussian (log-parabolic) interpolation of the peak at bin i."""
    if 0 < i < P.size - 1 and np.all(P[i - 1 : i + 2] > 0):
        a, b, c = np.log(P[i - 1 : i + 2])
        den = a - 2 * b + c
        shift = 0.5 * (a - c) / den if den < 0 else 0.0
        return float(f[i] + shift * (f[1] - f[0]))
    return float(f[i])


def excitation_frequencies(t, platform) -> np.ndarray:
    """Hz, the platform's dominant frequencies: peaks of each platform channel's
    periodogram (Hann window) above `EXCITATION_POWER` of its largest."""
    t = np.asarray(t, dtype=float)
    found = []
    for y in np.atleast_2d(np.asarray(platform, dtype=float).T):
        y = y - np.polyval(np.polyfit(t, y, 1), t)
        if not np.any(np.abs(y) > 1e-12):
            continue
        f, P = _periodogram(t, y, np.hanning(y.size))
        interior = (P[1:-1] > P[:-2]) & (P[1:-1] >= P[2:])
        idx = np.flatnonzero(interior) + 1
        if not idx.size:
            continue
        floor = float(np.median(P[1:]))
        idx = idx[(P[idx] > EXCITATION_POWER * P[idx].max()) & (P[idx] > SIGNIFICANCE * floor)]
        idx = idx[np.argsort(-P[idx])][:EXCITATION_LINES]  # a still platform's noise has none
        found += [_refine(f, P, i) for i in idx]
    return np.unique(np.round(np.asarray(found, dtype=float), 6))


def _forced_removed(t, y, excitation):
    """y less its least-squares fit on a line and sinusoids at the excitation's
    frequencies, their harmonics and their pairwise sums and differences (the
    nonlinear response's strongest lines): the free response and the noise."""
    cols = [np.ones_like(t), t - t[0]]
    lines = {round(k * fe, 9) for fe in excitation for k in range(1, HARMONICS + 1)}
    lines |= {round(abs(a + s * b), 9) for a in excitation for b in excitation for s in (1, -1) if a < b}
    for fe in sorted(x for x in lines if x * (t[-1] - t[0]) >= 1.0):
        w = 2 * math.pi * fe * (t - t[0])
        cols += [np.sin(w), np.cos(w)]
    X = np.stack(cols, axis=1)
    return y - X @ np.linalg.lstsq(X, y, rcond=None)[0]


def spectral_peaks(t, y, *, excitation=(), channel="") -> list[Peak]:
    """The significant free-response peaks of one channel (strongest first, at most
    `PEAKS_PER_CHANNEL`), with the forced response at the `excitation` frequencies
    (Hz) removed and peaks near them excluded (see the module's text). The
    periodogram's window is a half-Hann taper, flat at the start: a free response is
    largest just after the release, which a symmetric window would weigh down."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if y.size < MIN_PEAK_SAMPLES:
        return []
    span = float(t[-1] - t[0])
    y = _forced_removed(t, y, excitation)
    window = np.cos(0.5 * math.pi * np.arange(y.size) / (y.size - 1)) ** 2
    f, P = _periodogram(t, y, window)
    floor = float(np.median(P[1:]))
    if not floor > 0:
        return []
    interior = (P[1:-1] > P[:-2]) & (P[1:-1] >= P[2:])
    idx = np.flatnonzero(interior) + 1
    idx = idx[(P[idx] > SIGNIFICANCE * floor) & (f[idx] >= MIN_CYCLES / span)]
    forced = np.asarray([k * fe for fe in excitation for k in range(1, HARMONICS + 1)])
    accepted: list[tuple[float, float]] = []
    for i in idx[np.argsort(-P[idx])]:
        fi = _refine(f, P, i)
        if forced.size and np.any(np.abs(fi - forced) <= EXCLUDE_RELATIVE * forced):
            continue
        if any(abs(fi - fa) <= SEPARATION_RELATIVE * fa for fa, _ in accepted):
            continue  # the same mode, seen again through the window
        if any(P[i] < LEAKAGE_MARGIN * pa / (math.pi * (fi - fa) * span) ** 2 for fa, pa in accepted):
            continue  # a stronger peak's leakage
        if is_combination(fi, [fa for fa, _ in accepted], span):
            continue
        accepted.append((fi, float(P[i])))
        if len(accepted) == PEAKS_PER_CHANNEL:
            break
    return [Peak(fa, pa / floor, channel) for fa, pa in accepted]


def is_combination(f, stronger, span) -> bool:
    """Whether f is a sum or difference of two stronger peaks (within `COMBINATION`
    relative, or two bins: a modulated mode's sidebands smear): the slow swing modulating a fast mode gives sidebands
    at f_fast +- f_slow, lines of no mode."""
    tol = max(COMBINATION * f, 2.0 / span)
    return any(abs(f - abs(a + s * b)) <= tol for i, a in enumerate(stronger) for b in stronger[i + 1 :]
               for s in (1, -1))


def merge_peaks(peaks) -> list[Peak]:
    """One peak per mode over a record's channels: peaks within `SEPARATION_RELATIVE`
    of a stronger one are dropped, and combination lines of the stronger ones."""
    out: list[Peak] = []
    for p in sorted(peaks, key=lambda p: -p.snr):
        if any(abs(p.frequency_hz - q.frequency_hz) <= SEPARATION_RELATIVE * q.frequency_hz for q in out):
            continue
        out.append(p)
    return out


def initial_state(t, y, *, modes_hz=(), tests: int = 1) -> InitialEstimate:
    """One angle's value and rate at t[0] from a linear regression over the samples
    given (the caller chooses the window, `initial_samples`): a polynomial of degree
    `POLY_DEGREE` in t - t[0] plus a cos and a sin at each frequency of `modes_hz`
    (Hz, strongest first) of which the window holds `MODE_CYCLES` periods or more
    and which lies 1 / window or more from a stronger one (resolved in the window),
    each also times t - t[0] (the mode's decay and the peak's frequency error, to
    first order). The angle is the
    model at t[0], the rate its derivative there, with standard errors from the
    residual variance. The rate is kept where |rate / se| exceeds Student's t at
    `RATE_ALPHA` / (2 `tests`) (two-sided, Bonferroni over the `tests` rates of the
    record), else set to 0 (a release from rest)."""
    t = np.asarray(t, dtype=float) - float(t[0])
    y = np.asarray(y, dtype=float)
    span = float(t[-1]) if t.size > 1 else 0.0
    cols = [t**k for k in range(POLY_DEGREE + 1)]
    value = [1.0] + [0.0] * POLY_DEGREE  # d/d coef of the model at t = 0
    slope = [0.0, 1.0] + [0.0] * (POLY_DEGREE - 1)  # of its derivative at t = 0
    used = []
    for f in (float(f) for f in modes_hz):  # strongest first
        if any(abs(f - g) < 1.0 / span for g in used):
            continue  # not resolved from a stronger one in the window (a sideband)
        if f * span >= MODE_CYCLES and len(cols) + 4 < t.size:
            w = 2 * math.pi * f
            c, sn = np.cos(w * t), np.sin(w * t)
            # cos - 1: the constant keeps the value at t = 0; t cos, t sin: the mode's decay over
            # the window and the peak's frequency error, to first order
            cols += [c - 1.0, sn, t * c, t * sn]
            value += [0.0, 0.0, 0.0, 0.0]
            slope += [0.0, w, 1.0, 0.0]
            used.append(round(f, 5))
    X = np.stack(cols, axis=1)
    if t.size <= X.shape[1]:
        raise ValueError(f"initial_state: {t.size} samples cannot fit {X.shape[1]} coefficients")
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    dof = t.size - X.shape[1]
    s2 = float(np.sum((y - X @ coef) ** 2)) / dof
    cov = s2 * np.linalg.pinv(X.T @ X)
    gv, gs = np.asarray(value), np.asarray(slope)
    angle, rate = float(gv @ coef), float(gs @ coef)
    angle_se, rate_se = math.sqrt(max(gv @ cov @ gv, 0.0)), math.sqrt(max(gs @ cov @ gs, 0.0))
    threshold = float(stats.t.isf(RATE_ALPHA / (2 * max(tests, 1)), dof))
    t_value = rate / rate_se if rate_se > 0 else (math.inf if rate else 0.0)
    kept = abs(t_value) > threshold
    return InitialEstimate(angle=angle, rate=rate if kept else 0.0, angle_se=angle_se, rate_se=rate_se,
                           rate_estimate=rate, t_value=float(t_value), threshold=threshold, samples=int(t.size),
                           modes_hz=tuple(used))


def initial_samples(dt: float, fastest_hz: float) -> int:
    """How many first samples the initial state's regression spans: `INITIAL_PERIODS`
    of the fastest peak, at least `INITIAL_SAMPLES`."""
    if not fastest_hz > 0:
        return INITIAL_SAMPLES
    return max(INITIAL_SAMPLES, int(round(INITIAL_PERIODS / (fastest_hz * dt))) + 1)


# --- frequencies to parameters ---


CHUNK = 128
"""Parameter sets linearised per compiled call: every batch is padded to a multiple
of it, so that one compilation (about 2 s) serves every grid."""


@jit
def _state_matrices(params):
    return jax.lax.map(_jacobian, params)


def _eigenvalues(params_list) -> np.ndarray:
    """(n, d) eigenvalues of the model linearised at rest in calm water, one row per
    parameter set: `params_list` is a list of sets of one structure, or a stacked
    batch (leading axis n). Linearised in chunks of `CHUNK`."""
    if isinstance(params_list, list):
        sets = [dataclasses.replace(p, sea=None) for p in params_list]
        groups: dict = {}
        for i, p in enumerate(sets):  # one batch per structure (the clamp and the law are static)
            groups.setdefault(jax.tree_util.tree_structure(p), []).append(i)
        rows: list = [None] * len(sets)
        for idx in groups.values():
            for i, row in zip(idx, _eigenvalues(_stack([sets[i] for i in idx]))):
                rows[i] = row
        width = max(r.size for r in rows)
        return np.stack([np.pad(r, (0, width - r.size), constant_values=np.nan) for r in rows])
    batch = dataclasses.replace(params_list, sea=None)
    n = int(np.shape(batch.bodies.m1)[0])
    pad = -n % CHUNK
    batch = jax.tree_util.tree_map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]), batch)
    out = []
    for i in range(0, n + pad, CHUNK):
        part = jax.tree_util.tree_map(lambda x: x[i : i + CHUNK], batch)
        out.append(np.linalg.eigvals(np.asarray(_state_matrices(part))))
    return np.concatenate(out)[:n]


def damped_frequencies(params_list) -> list[np.ndarray]:
    """Hz, the damped frequencies |Im lambda| / 2 pi of the oscillating modes of each
    parameter set, linearised at rest in calm water (one of each conjugate pair),
    ascending."""
    return [np.sort(row.imag[np.isfinite(row) & (row.imag > 1e-9)]) / (2 * math.pi)
            for row in _eigenvalues(params_list)]


def mode_range(params_list) -> tuple[float, float]:
    """Hz, the fastest and the slowest natural frequency |lambda| / 2 pi of an
    oscillating mode over the parameter sets (0, 0 if none oscillates)."""
    lam = _eigenvalues(params_list).ravel()
    w = np.abs(lam[np.isfinite(lam) & (np.abs(np.imag(lam)) > 1e-9)]) / (2 * math.pi)
    return (float(w.max()), float(w.min())) if w.size else (0.0, 0.0)


def peak_weight(p: Peak) -> float:
    """A peak's weight in the match: 1 at the significance level, one more per decade
    of power above it (a strong mode outweighs a marginal line)."""
    return 1.0 + math.log10(max(p.snr / SIGNIFICANCE, 1.0))


def match_cost(peaks: list[list[Peak]], model_hz: list[np.ndarray]) -> float:
    """Sum over records and peaks of the capped squared log distance from each peak to
    the nearest damped frequency of that record's model, weighted by `peak_weight`."""
    total = 0.0
    for pk, fm in zip(peaks, model_hz):
        for p in pk:
            d = CAP if fm.size == 0 else float(np.min(np.abs(np.log(p.frequency_hz) - np.log(fm))))
            total += peak_weight(p) * min(d, CAP) ** 2
    return total


def _with(params, names, values):
    for nm, v in zip(names, values):
        params = set_param(params, nm, v, edge_units=False)
    return params


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _batch(params, names, rows):
    """One record's parameters (sea dropped) with each row (G, k) of SI values set: a
    stacked batch of G sets."""
    rows = np.asarray(rows, dtype=float)
    p = dataclasses.replace(params, sea=None)
    stacked = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[None], rows.shape[0], axis=0), p)
    return _with(stacked, names, [rows[:, j] for j in range(len(names))])


def _record_frequencies(base_params, names, rows) -> list[list[np.ndarray]]:
    """[record][row] damped frequencies, each record linearised as its own batch (records
    may differ in structure: clamp, control law)."""
    return [damped_frequencies(_batch(p, names, rows)) for p in base_params]


def _grid_costs(base_params, peaks, names, grid):
    """Cost of every grid point (G, k) of SI values: every record's parameters with the
    values set."""
    freqs = _record_frequencies(base_params, names, grid)
    return np.array([match_cost(peaks, [f[g] for f in freqs]) for g in range(grid.shape[0])])


def sensitivities(base_params, peaks, names, values) -> np.ndarray:
    """For each named (positive) parameter, max over the records' peaks of
    |d log f / d log p| of the model mode nearest each peak at `values` (SI), by
    central differences of 10 %: how far the peaks seen inform the parameter (the
    joint's stiffness moves the relative mode, but not the pendulum's peak that a
    record without the relative mode shows)."""
    rows = [np.array(values, dtype=float)]
    for j in range(len(names)):
        for step in (-0.1, 0.1):
            v = np.array(values, dtype=float)
            v[j] *= math.exp(step)
            rows.append(v)
    out = np.zeros(len(names))
    for r, freqs in enumerate(_record_frequencies(base_params, names, rows)):
        centre = freqs[0]
        if not centre.size:
            continue
        nearest = [int(np.argmin(np.abs(np.log(p.frequency_hz) - np.log(centre)))) for p in peaks[r]]
        for j in range(len(names)):
            lo, hi = freqs[1 + 2 * j], freqs[2 + 2 * j]
            if lo.size == centre.size == hi.size:
                for k in nearest:
                    out[j] = max(out[j], abs(math.log(hi[k] / lo[k])) / 0.2)
    return out


def spectral_start(base_params, peaks, names, values, bounds) -> dict:
    """Values (SI) of the named positive parameters whose model best matches the peaks.

    `base_params`: each record's parameters (with the other starts applied);
    `peaks[r]`: record r's peaks; `values`: the starts (SI); `bounds[j]`: (lo, hi) SI
    limits of each. Only parameters with a sensitivity above `SENSITIVITY` are
    searched (the `MAX_SPECTRAL` most sensitive). Returns {"names", "values",
    "cost_start", "cost", "sensitivity"}: the values found (the others unchanged)."""
    values = np.asarray(values, dtype=float)
    result = {"names": [], "values": values.tolist(), "sensitivity": {}, "cost_start": None, "cost": None}
    # only records with peaks inform the search (and the sensitivities)
    keep = [r for r, pk in enumerate(peaks) if pk]
    base_params = [dataclasses.replace(base_params[r], sea=None) for r in keep]  # the sea moves no mode
    peaks = [peaks[r] for r in keep]
    if not names or not peaks:
        return result
    sens = sensitivities(base_params, peaks, names, values)
    result["sensitivity"] = {nm: round(float(s), 4) for nm, s in zip(names, sens)}
    chosen = [j for j in np.argsort(-sens) if sens[j] > SENSITIVITY][:MAX_SPECTRAL]
    if not chosen:
        return result
    k = len(chosen)
    lo = np.array([max(values[j] / GRID_SPAN, bounds[j][0]) for j in chosen])
    hi = np.array([min(values[j] * GRID_SPAN, bounds[j][1]) for j in chosen])
    sub = [names[j] for j in chosen]
    fixed = [nm for j, nm in enumerate(names) if j not in chosen]
    fixed_values = [values[j] for j in range(len(names)) if j not in chosen]
    bases = [_with(p, fixed, fixed_values) for p in base_params]

    def grid(lo, hi, n):
        axes = [np.exp(np.linspace(math.log(a), math.log(b), n)) for a, b in zip(lo, hi)]
        return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1), axes

    start_cost = _grid_costs(bases, peaks, sub, values[chosen][None, :])[0]
    lo2, hi2 = lo, hi
    for n in [GRID_POINTS[k]] + [REFINE_POINTS[k]] * REFINEMENTS:  # the coarse grid, then the refinements
        pts, axes = grid(lo2, hi2, n)
        costs = _grid_costs(bases, peaks, sub, pts)
        best = pts[int(np.argmin(costs))]
        step = np.array([math.log(a[1] / a[0]) if a.size > 1 else 0.0 for a in axes])
        lo2 = np.maximum(best * np.exp(-step), lo)
        hi2 = np.minimum(best * np.exp(step), hi)
    out = values.copy()
    out[chosen] = best
    result.update(names=sub, values=out.tolist(), cost_start=float(start_cost), cost=float(np.min(costs)))
    return result


def scatter(rng, centre, spreads, bounds, n) -> np.ndarray:
    """n points about `centre` (internal coordinates: log for positive parameters),
    normal with the given `spreads` per coordinate, clipped to `bounds` (internal)."""
    centre = np.asarray(centre, dtype=float)
    pts = centre + rng.normal(size=(n, centre.size)) * np.asarray(spreads, dtype=float)
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    return np.clip(pts, lo, hi)
