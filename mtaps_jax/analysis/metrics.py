"""Performance and validity metrics of a run (the paper's Figs. 4 to 9 and Table 2).

All angles are crane-frame; metrics that report angles return degrees. The
"steady state" is the last third of the run. Functions take a `Trajectory` (or its
arrays) and work under `jit`/`vmap` except `projected_area` and `summary`, which run
on the host (NumPy).

**Sampling.** A metric must not depend on how often a user saves the state: 0.1 Hz
saving would otherwise report a fraction of a 10 s sway's amplitude. The metrics
are computed on their own grid (`metric_times`) at `metric_rate`, at least
`SAMPLES_PER_FASTEST_PERIOD` samples per period of the linearised model's fastest
mode (`analysis.linear`), and between the samples they read the solution as a cubic
Hermite curve through the saved angles and rates (amplitudes, extreme angles) or as
a straight line (shares of time and crossing times), so that they agree with a
1 kHz sampling within `METRIC_ACCURACY_DEG` and 0.5 % (tests/test_validity.py).

**Validity.** The model holds while the hoist cable is taut (a slack cable's
tension would be negative), the cable and the SBP stay away from the spherical
angles' singularity at |psi| = 90 deg, and each tagline stays on the side of the
ASPD from which it resists the sway (`validity`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._xla import jit
from ..model.control import resisting_cosines
from ..model.dynamics import evaluate, fixed
from ..model.kinematics import tagline_outlets
from ..model.presets import with_control
from ..model.simulate import save_times
from ..sea.motion import sinusoids
from .linear import fastest_mode_hz

ANGLES = ("theta1", "psi1", "theta2", "psi2")
SETTLING_BAND_DEG = 0.25
"""Settling widens the steady-state envelope by this much (deg) on each side."""

SAMPLES_PER_FASTEST_PERIOD = 20
"""Metric samples per period of the fastest linear mode. The angles' extremes, read on
the Hermite curve, would need only 10 (a sinusoid's peak is then found within
(2 pi / 10)^4 / 384, about 4e-4, of its amplitude); the forces have no rates saved,
and a sharp peak of an operator's pull or a short excursion of a command out of its
band needs 20 to stay within 0.5 % of a 1 kHz sampling (10 gave up to 4.5 % on the
operator's peak and 1.7 % on the saturation in a study of 38 runs)."""
MIN_METRIC_RATE_HZ = 40.0
"""Hz, the metrics' rate when every mode is slow, as with the presets' rigid clamp
(0.9 Hz on the prototype under MTAPS): the sea's periods (6 s and more) are then
sampled 240 times a period or more. The exact law's switches set it, not the sea: a
line's share of time out of its band, read on straight lines, missed a 1 kHz
sampling by 0.58 % at 20 Hz and by 0.10 % at 40 Hz (prototype, hmclm, `stewart-table2`,
60 s from theta1 = theta2 = 10 deg)."""
MAX_METRIC_RATE_HZ = 2000.0
"""Hz, the cap on the metrics' rate (a joint of absurd stiffness); `metric_rate` says
when it binds."""
METRIC_ACCURACY_DEG = 1e-3
"""deg, the agreement of angle metrics with a 1 kHz sampling that the metric grid is
built for (tests/test_validity.py measures it)."""

SLACK_FRACTION = 0.1
"""The hoist cable is slack below this fraction of its static tension: DNV-RP-H103's
slack sling criterion for lifts through the wave zone (the hydrodynamic force at most
0.9 times the minimum static tension, so that snap loads are avoided: the tension
stays above 10 % of the static one). Below it the model, which holds the cable
straight, is no longer valid."""
MAX_PSI_DEG = 60.0
"""deg, the largest |psi1| or |psi2| at which results are trusted: the spherical angles
(Eq. 2) are singular at 90 deg (cos psi in the mass matrix), and the paper's
small-sway analysis stays far below."""


def metric_rate(params, *, fastest_hz: float | None = None) -> tuple[float, str | None]:
    """Hz, the metrics' sampling rate for `params` (one set or a stacked batch), and a
    note when the cap `MAX_METRIC_RATE_HZ` binds (else None)."""
    f = fastest_mode_hz(params) if fastest_hz is None else fastest_hz
    rate = max(MIN_METRIC_RATE_HZ, math.ceil(SAMPLES_PER_FASTEST_PERIOD * f))
    if rate > MAX_METRIC_RATE_HZ:
        return MAX_METRIC_RATE_HZ, (
            f"the model's fastest mode ({f:.4g} Hz) is sampled at the cap of {MAX_METRIC_RATE_HZ:g} Hz, "
            f"under {SAMPLES_PER_FASTEST_PERIOD} samples a period; that mode's content in the metrics is approximate"
        )
    return float(rate), None


def metric_times(duration: float, rate: float):
    """The metrics' grid: uniform over [0, duration] at `rate` Hz, both ends included."""
    return save_times(duration, rate)


def _window(n: int) -> int:
    """Index where the last third of n samples starts."""
    return (2 * n) // 3


def _hermite_extrema(t, q, qd):
    """Per interval of the grid, the largest and smallest value of the cubic Hermite
    curve through (q, qd) at its ends: two (n - 1, k) arrays."""
    h = (t[1:] - t[:-1])[:, None]
    q0, q1, m0, m1 = q[:-1], q[1:], h * qd[:-1], h * qd[1:]
    # p(s) = (2s^3 - 3s^2 + 1) q0 + (s^3 - 2s^2 + s) m0 + (-2s^3 + 3s^2) q1 + (s^3 - s^2) m1
    d = q0 - q1
    a, b, c = 6.0 * d + 3.0 * (m0 + m1), -6.0 * d - 4.0 * m0 - 2.0 * m1, m0  # p'(s) = a s^2 + b s + c

    def p(s):
        s2, s3 = s * s, s * s * s
        return (2 * s3 - 3 * s2 + 1) * q0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * q1 + (s3 - s2) * m1

    disc = b * b - 4.0 * a * c
    # the double where keeps gradients finite where disc <= 0 (sqrt's derivative at 0 is inf)
    sq = jnp.where(disc > 0, jnp.sqrt(jnp.where(disc > 0, disc, 1.0)), 0.0)
    # the numerically stable pair of roots; a linear p' (a = 0) has the one root -c / b,
    # which is the pair's second (qq = -b there)
    qq = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    safe = lambda x: jnp.where(x == 0, 1.0, x)  # noqa: E731
    roots = [qq / safe(a), c / safe(qq)]
    valid = [(disc >= 0) & (a != 0) & (qq != 0), (disc >= 0) & (qq != 0)]
    hi, lo = jnp.maximum(q0, q1), jnp.minimum(q0, q1)
    for s, ok in zip(roots, valid):
        inside = ok & (s > 0) & (s < 1)
        v = p(jnp.clip(s, 0.0, 1.0))
        hi = jnp.where(inside, jnp.maximum(hi, v), hi)
        lo = jnp.where(inside, jnp.minimum(lo, v), lo)
    return hi, lo


def amplitude_deg(q, qd=None, t=None):
    """(max - min) / 2 of each angle over the last third, deg. q: (n, 4) rad.

    With the rates `qd` (rad/s) and times `t` (s), the extremes between samples are
    read from the cubic Hermite curve through them (the metrics' way); without, from
    the samples alone.
    """
    start = _window(q.shape[0])
    if qd is None:
        w = q[start:]
        return jnp.degrees(w.max(0) - w.min(0)) / 2.0
    assert t is not None  # given with the rates
    hi, lo = _hermite_extrema(t[start:], q[start:], qd[start:])
    return jnp.degrees(hi.max(0) - lo.min(0)) / 2.0


def rms_deg(q):
    """The RMS about the mean of each angle over the last third, deg. q: (n, k) rad on
    a uniform grid (the metrics'). Twice it is the significant amplitude: for a
    narrow-band Gaussian sway, the mean of the highest third of its amplitudes."""
    w = q[_window(q.shape[0]):]
    return jnp.degrees(jnp.sqrt(jnp.mean((w - w.mean(0)) ** 2, axis=0)))


EXPOSURE_S = 3 * 3600.0
"""The exposure of the most probable maximum, s: 3 h, the standard duration of a
short-term sea state (DNV-RP-C205), for which a sea's statistics are taken as
stationary."""


def most_probable_max_deg(q, qd, exposure_s=EXPOSURE_S):
    """The most probable largest |angle| over `exposure_s`, deg, of each angle taken as
    a narrow-band Gaussian process (Rayleigh peaks) with the last third's statistics:
    |mean| + sigma sqrt(2 ln(exposure / T_z)), T_z = 2 pi sigma / sigma_rate the mean
    zero-upcrossing period (Rice). q (n, k) rad and qd (n, k) rad/s on a uniform grid."""
    start = _window(q.shape[0])
    w, wd = q[start:], qd[start:]
    sigma = jnp.sqrt(jnp.mean((w - w.mean(0)) ** 2, axis=0))
    sigma_rate = jnp.sqrt(jnp.mean((wd - wd.mean(0)) ** 2, axis=0))
    tz = 2.0 * jnp.pi * sigma / jnp.where(sigma_rate > 0, sigma_rate, 1.0)
    crossings = jnp.maximum(exposure_s / jnp.where(tz > 0, tz, 1.0), 1.0)
    return jnp.degrees(jnp.abs(w.mean(0)) + sigma * jnp.sqrt(2.0 * jnp.log(crossings)))


def max_abs_deg(q, qd, t):
    """The largest |angle| over the whole run, deg, per column (Hermite reading)."""
    hi, lo = _hermite_extrema(t, q, qd)
    return jnp.degrees(jnp.maximum(hi.max(0), -lo.min(0)))


MIN_REFERENCE_AMPLITUDE_DEG = 1e-6
"""Below this uncontrolled amplitude (a calm sea) a reduction is undefined: NaN."""


def reduction_pct(amp_controlled, amp_none):
    """100 (1 - A_controlled / A_none) per angle, and their mean over the angles that
    have one; NaN (not applicable, and no division by zero) where the uncontrolled run
    does not sway (A_none below `MIN_REFERENCE_AMPLITUDE_DEG`: a calm sea, or an angle
    the sea does not drive, such as theta under waves from the beam), a NaN mean where
    no angle sways."""
    ok = amp_none > MIN_REFERENCE_AMPLITUDE_DEG
    r = jnp.where(ok, 100.0 * (1.0 - amp_controlled / jnp.where(ok, amp_none, 1.0)), jnp.nan)
    n = ok.sum(-1)
    mean = jnp.where(n > 0, jnp.where(ok, r, 0.0).sum(-1) / jnp.maximum(n, 1), jnp.nan)
    return r, mean


def time_share(t, excess):
    """Share of [t0, tn] (0 to 1) during which any column of `excess` (n, k) is
    positive, reading each column as a straight line between samples.

    On one interval a straight line is positive on a leading part, a trailing part,
    all or none of it; the union over columns is the longest leading part plus the
    longest trailing part, at most the whole interval.
    """
    a, b = excess[:-1], excess[1:]
    safe = lambda x: jnp.where(x == 0, 1.0, x)  # noqa: E731
    lead = jnp.where(a > 0, jnp.where(b > 0, 1.0, a / safe(a - b)), 0.0)
    trail = jnp.where((a <= 0) & (b > 0), b / safe(b - a), 0.0)
    frac = jnp.minimum(1.0, lead.max(-1) + trail.max(-1))
    dt = t[1:] - t[:-1]
    return (frac * dt).sum() / (t[-1] - t[0])


def _last_exit(t, excess):
    """The last sample with `excess` > 0 (outside; -1 if none) and the time, read on a
    straight line to the next sample, at which `excess` falls to 0 after it."""
    n = t.shape[0]
    last_out = jnp.max(jnp.where(excess > 0, jnp.arange(n), -1))
    k = jnp.clip(last_out, 0, n - 2)
    a, b = excess[k], excess[k + 1]
    return last_out, t[k] + (t[k + 1] - t[k]) * a / jnp.where(a - b == 0, 1.0, a - b)


def settling_time(t, q):
    """First time after which theta2 and psi2 stay inside their steady-state envelope.

    The envelope of each is its range over the last third widened by 0.25 deg; the
    moment of the last re-entry is read on a straight line between the samples.
    Returns NaN when the run never settles: when the last third itself is not steady
    (its second half leaves the first half's envelope, widened alike: a growing or
    drifting sway), or when the angles were still outside the envelope as the last
    third began. A run that starts inside the envelope settles at t0 (see `summary`,
    which reports a run from rest as not applicable).
    """
    n = t.shape[0]
    start = _window(n)
    mid = (start + n) // 2
    band = jnp.radians(SETTLING_BAND_DEG)
    s = q[:, 2:]
    lo = s[start:].min(0) - band
    hi = s[start:].max(0) + band
    drifting = jnp.any((s[mid:].min(0) < s[start:mid].min(0) - band) | (s[mid:].max(0) > s[start:mid].max(0) + band))
    out_by = jnp.maximum(s - hi, lo - s).max(axis=1)  # > 0 outside the envelope
    last_out, cross = _last_exit(t, out_by)
    settle = jnp.where(last_out < 0, t[0], cross)
    never = drifting | (last_out + 1 >= start)
    return jnp.where(never, jnp.nan, settle)


TRANSIENT_BAND_DEG = 0.5
"""An initial sway has settled when theta2 and psi2 stay this close to the run from rest."""


def transient_settling_time(t, q, q_rest, band_deg=TRANSIENT_BAND_DEG):
    """First time after which theta2 and psi2 stay within `band_deg` of the same
    scenario started from rest (same sea, phases, gains): how long the initial sway
    takes to die out, whatever the sea keeps up. The moment of the last exit is read
    on a straight line between the samples; t[0] when they never leave the band; NaN
    when they are outside it at the last sample (not settled within the run).

    Unlike `settling_time`, which asks when the sway enters its own steady envelope
    and is NaN for most 40 s runs under ss3 and ss4, this separates the transient
    from the forced response; both are reported (docs/model.md, section 8)."""
    d = jnp.abs(q[:, 2:] - q_rest[:, 2:])
    # A non-finite sample is never inside; replaced before the reduction, since XLA's
    # CPU max over a long axis does not always propagate NaN (measured: 30,001 rows).
    d = jnp.where(jnp.isnan(d), jnp.inf, d)
    last_out, cross = _last_exit(t, d.max(axis=1) - jnp.radians(band_deg))
    return jnp.where(last_out < 0, t[0], jnp.where(last_out >= t.shape[0] - 1, jnp.nan, cross))


def saturation_pct(traj, params):
    """Percentage of time with a line's command outside its band (`tension`) or an
    operator's command above the safe force (`operator`), reading the commands as
    straight lines between samples. Detached lines and operators (control none,
    mtaps) are not counted."""
    lo, hi = params.taglines.band
    cmd = traj.tension_cmd
    tol = 1e-9  # N: a command at a bound is inside the band
    lines = jnp.concatenate([lo - cmd - tol, cmd - hi - tol], axis=-1)
    lines = jnp.where(params.taglines.enabled > 0, lines, -1.0)
    ops = jnp.where(params.operators.enabled > 0, traj.operator_cmd - params.operators.safe_force - tol, -1.0)
    return 100.0 * time_share(traj.t, lines), 100.0 * time_share(traj.t, ops)


def static_cable_tension(params):
    """N, the hoist cable's tension with the system at rest in calm water (all angles
    and rates zero), with the parameters' own control: the weight of the ASPD and the
    SBP less the lines' lift at their minimum tension (Eq. 25), plus the operators'
    taut pull under HMCLM. The slack criterion's reference. Rest is the equilibrium
    without control; the lines' net pull shifts the controlled one by a fraction of
    a degree, which changes this tension by well under 0.1 %."""
    calm = dataclasses.replace(params, sea=sinusoids())
    y = jnp.zeros(8, dtype=params.bodies.m1.dtype)
    return evaluate(jnp.zeros((), y.dtype), y, calm, fixed(calm)).cable_tension


def line_cosines(params, aspd):
    """Each tagline's direction cosine on the axis it resists, at every sample, (n, 4):
    positive while the outlet is on its side of the ASPD (F ahead of P1 along x2, K
    behind, N on the -y2 side, S on the +y2 side; `model.params.line_sides_at_rest` at
    rest). A line at or below zero has been carried past its outlet."""
    r = tagline_outlets(params.crane)[:, :, None] - aspd.T[None]  # (4, 3, n)
    return resisting_cosines(r / jnp.sqrt((r * r).sum(1, keepdims=True)))


def validity(params, traj, *, slack_fraction=SLACK_FRACTION):
    """The model's limits of validity over a whole run, as traced arrays (jit/vmap):

    - `static_cable_tension_N`, `min_cable_tension_N` and their ratio; `slack`, the
      minimum below `slack_fraction` of the static tension (DNV-RP-H103's criterion,
      `SLACK_FRACTION`), and `slack_pct`, the share of time below it;
    - `max_abs_psi_deg` (psi1, psi2), against `MAX_PSI_DEG`;
    - `min_line_cosine` (F, N, S, K), +inf when the lines are detached; a line at or
      below 0 was carried past its outlet;
    - `valid`: none of these limits is crossed.
    """
    static = static_cable_tension(params)
    tension = traj.cable_tension
    slack = 100.0 * time_share(traj.t, (slack_fraction * static - tension)[:, None])
    psi = max_abs_deg(traj.q[:, 1::2], traj.qd[:, 1::2], traj.t)
    cosines = jnp.where(params.taglines.enabled > 0, line_cosines(params, traj.aspd).min(0), jnp.inf)
    # Slack is judged on the minimum (accurate to 1e-4 of it on the metrics' grid), not on
    # the share of time, which a brief dip resolves only roughly.
    slack_now = tension.min() < slack_fraction * static
    valid = ~slack_now & jnp.all(psi <= MAX_PSI_DEG) & jnp.all(cosines > 0)
    return {
        "static_cable_tension_N": static,
        "min_cable_tension_N": tension.min(),
        "min_cable_tension_ratio": tension.min() / static,
        "slack": slack_now,
        "slack_pct": slack,
        "max_abs_psi_deg": psi,
        "min_line_cosine": cosines,
        "valid": valid,
    }


def run_metrics(params, traj, y0=None, *, slack_fraction=SLACK_FRACTION):
    """Every metric of one run on the metrics' grid, as traced arrays (jit/vmap):
    amplitudes (deg, Hermite reading), peak tensions and operator forces (N),
    saturation (%), settling time (s; NaN when it never settles or, given `y0` at
    rest, when it does not apply), solver steps, the run's `Trajectory.status` and
    `validity`'s entries."""
    sat_t, sat_o = saturation_pct(traj, params)
    settle = settling_time(traj.t, traj.q)
    if y0 is not None:
        settle = jnp.where(jnp.all(y0 == 0), jnp.nan, settle)
    return {
        "amplitude_deg": amplitude_deg(traj.q, traj.qd, traj.t),
        "rms_deg": rms_deg(traj.q),
        "most_probable_max_deg": most_probable_max_deg(traj.q, traj.qd),
        "peak_tension_N": traj.tension.max(0),
        "peak_operator_force_N": traj.operator.max(0),
        "saturation_tension_pct": sat_t,
        "saturation_operator_pct": sat_o,
        "settling_time_s": settle,
        "num_steps": traj.num_steps,
        "status": traj.status,
        **validity(params, traj, slack_fraction=slack_fraction),
    }


def lines_past_outlet(v) -> list[str]:
    """The lines (F, N, S, K) that `validity`'s entries `v` find carried past their
    outlets (host values)."""
    return [n for n, c in zip(("F", "N", "S", "K"), np.asarray(v["min_line_cosine"])) if c <= 0]


def validity_warnings(v, *, slack_fraction=SLACK_FRACTION, what="the run") -> list[str]:
    """Plain-text warnings for the validity entries `v` of one run (host values)."""
    out = []
    if bool(v["slack"]):
        out.append(
            f"{what}: the hoist cable goes slack: its tension falls to {float(v['min_cable_tension_N']):.4g} N, "
            f"{100 * float(v['min_cable_tension_ratio']):.1f} % of the static {float(v['static_cable_tension_N']):.4g} N, "
            f"below {100 * slack_fraction:g} % for {float(v['slack_pct']):.2f} % of the time (DNV-RP-H103's criterion); "
            "the model holds the cable straight and is not valid there. A joint released pre-bent (theta1 != theta2) "
            "or a violent sea are the usual causes"
        )
    psi = np.asarray(v["max_abs_psi_deg"])
    if np.any(psi > MAX_PSI_DEG):
        out.append(
            f"{what}: |psi1|, |psi2| reach {psi[0]:.1f}, {psi[1]:.1f} deg, beyond the {MAX_PSI_DEG:g} deg the "
            "model is trusted to (the spherical angles are singular at 90 deg)"
        )
    past = lines_past_outlet(v)
    if past:
        out.append(
            f"{what}: the ASPD is carried past the outlet of line(s) {', '.join(past)}, which then pull the way of "
            "the sway instead of against it; the tension law does not hold there"
        )
    return out


def hull_area(points) -> float:
    """Area of the convex hull of 2-D points (Andrew's monotone chain), m^2."""
    pts = np.unique(np.asarray(points, dtype=float), axis=0)
    if len(pts) < 3:
        return 0.0
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def half(seq):
        chain = []
        for p in seq:
            while len(chain) >= 2 and cross(chain[-2], chain[-1], p) <= 0:
                chain.pop()
            chain.append(p)
        return chain[:-1]

    hull = np.array(half(pts) + half(pts[::-1]))
    x, y = hull[:, 0], hull[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def projected_area(traj) -> dict:
    """Convex-hull area of the horizontal (x2, y2) path over the last third, m^2, for the
    ASPD (P1) and the SBP's lower tip (Figs. 5 and 7)."""
    n = np.asarray(traj.t).shape[0]
    w = slice(_window(n), None)
    return {
        "aspd": hull_area(np.asarray(traj.aspd)[w, :2]),
        "sbp": hull_area(np.asarray(traj.tip)[w, :2]),
    }


def _none_if_nan(x):
    x = float(x)
    return None if math.isnan(x) else x


AMPLITUDE_DEFINITION = "half of max - min over the last third of the run"


_run_metrics_jit = jit(run_metrics)


def summary(params, traj, none_traj=None, y0=None, *, slack_fraction=SLACK_FRACTION, metrics=None,
            none_metrics=None, rest_traj=None) -> dict:
    """The metrics of one run as plain data (the `mtaps simulate --json` object, less
    `schema_version` and provenance). `traj` (and `none_traj`, the uncontrolled run
    for `reduction_pct`) are sampled on the metrics' grid (`metric_times`); `y0` is
    the initial state, for the settling time (not applicable to a run from rest);
    `rest_traj`, the same run from rest on the same grid, for the transient settling
    time (`transient_settling_time`; None when the run starts at rest). `metrics` and
    `none_metrics` are their `run_metrics`, when computed already (in the simulation's
    compiled call)."""
    at_rest = y0 is not None and not np.any(np.asarray(y0))
    if metrics is None:
        metrics = _run_metrics_jit(params, traj, slack_fraction=slack_fraction)
    if none_traj is not None and none_metrics is None:
        none_metrics = _run_metrics_jit(params_none(params), none_traj, slack_fraction=slack_fraction)
    m = jax.tree_util.tree_map(np.asarray, metrics)
    lo, hi = params.taglines.band
    safe = float(params.operators.safe_force)
    amp = m["amplitude_deg"]
    out: dict[str, Any] = {"amplitude_deg": dict(zip(ANGLES, map(float, amp)))}
    if none_traj is not None:
        mn = jax.tree_util.tree_map(np.asarray, none_metrics)
        red, mean = reduction_pct(amp, mn["amplitude_deg"])
        out["reduction_pct"] = {**dict(zip(ANGLES, map(_none_if_nan, red))), "mean": _none_if_nan(mean)}
    out.update(irregular_summary(m, mn if none_traj is not None else None))
    peak_op = m["peak_operator_force_N"]
    settle = None if at_rest else _none_if_nan(m["settling_time_s"])
    transient = None
    if rest_traj is not None and not at_rest:
        transient = _none_if_nan(transient_settling_time(jnp.asarray(traj.t), jnp.asarray(traj.q),
                                                         jnp.asarray(rest_traj.q)))
    out.update(
        settling_time_s=settle,
        settling_status="n/a: the run starts at rest" if at_rest else ("never settles" if settle is None else "settled"),
        transient_settling_s=transient,
        transient_status=("n/a: the run starts at rest" if at_rest else "not computed" if rest_traj is None
                          else "not settled within the run" if transient is None else "settled"),
        transient_band_deg=TRANSIENT_BAND_DEG,
        projected_area_m2=projected_area(traj),
        peak_tension_N=[float(v) for v in m["peak_tension_N"]],
        tension_band_N=[[float(a), float(b)] for a, b in zip(np.asarray(lo), np.asarray(hi))],
        peak_operator_force_N={"in_plane": float(peak_op[0]), "out_of_plane": float(peak_op[1])},
        safe_force_N=safe,
        operator_margin_N={"in_plane": safe - float(peak_op[0]), "out_of_plane": safe - float(peak_op[1])},
        saturation_pct={"tension": float(m["saturation_tension_pct"]), "operator": float(m["saturation_operator_pct"])},
        min_cable_tension_N=float(m["min_cable_tension_N"]),
    )
    cos = m["min_line_cosine"]
    out["validity"] = {
        "valid": bool(m["valid"]),
        "static_cable_tension_N": float(m["static_cable_tension_N"]),
        "min_cable_tension_N": float(m["min_cable_tension_N"]),
        "min_cable_tension_ratio": float(m["min_cable_tension_ratio"]),
        "slack_fraction": slack_fraction,
        "slack_time_pct": float(m["slack_pct"]),
        "max_abs_psi_deg": {"psi1": float(m["max_abs_psi_deg"][0]), "psi2": float(m["max_abs_psi_deg"][1])},
        "psi_limit_deg": MAX_PSI_DEG,
        "min_line_cosine": None if not np.all(np.isfinite(cos)) else dict(zip(("F", "N", "S", "K"), map(float, cos))),
        "warnings": validity_warnings(m, slack_fraction=slack_fraction),
    }
    if none_traj is not None:
        out["validity"]["warnings"] += validity_warnings(mn, slack_fraction=slack_fraction, what="the uncontrolled reference run")
    return out


IRREGULAR_DEFINITION = (
    "rms_deg: RMS about the mean over the last third; significant_amplitude_deg: 2 x rms_deg; "
    "reduction_significant_pct: 100 (1 - significant amplitude / the uncontrolled run's); most_probable_max_deg: "
    "the most probable largest |angle| over exposure_s (narrow-band Gaussian, Rayleigh peaks)"
)


def irregular_summary(m, none=None) -> dict:
    """The metrics for irregular seas from `run_metrics`' entries (and the uncontrolled
    run's, for the reduction): plain data, angles in deg (`IRREGULAR_DEFINITION`)."""
    rms = np.asarray(m["rms_deg"])
    out = {
        "rms_deg": dict(zip(ANGLES, map(float, rms))),
        "significant_amplitude_deg": dict(zip(ANGLES, map(float, 2.0 * rms))),
        "most_probable_max_deg": dict(zip(ANGLES, map(float, np.asarray(m["most_probable_max_deg"])))),
        "exposure_s": EXPOSURE_S,
        "irregular_definition": IRREGULAR_DEFINITION,
    }
    if none is not None:
        red, mean = reduction_pct(rms, np.asarray(none["rms_deg"]))
        out["reduction_significant_pct"] = {**dict(zip(ANGLES, map(_none_if_nan, red))), "mean": _none_if_nan(mean)}
    return out


def params_none(params):
    """`params` with control none: the reference run of a reduction."""
    return with_control(params, "none")
