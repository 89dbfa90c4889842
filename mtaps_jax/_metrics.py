"""Performance metrics of a run (the paper's Figs. 4 to 9 and Table 2).

All angles are crane-frame; metrics that report angles return degrees. The
"steady state" is the last third of the run. Functions take a `Trajectory` (or its
arrays) and work under `jit`/`vmap` except `projected_area` and `summary`, which run
on the host (NumPy).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

ANGLES = ("theta1", "psi1", "theta2", "psi2")
SETTLING_BAND_DEG = 0.25
"""Settling widens the steady-state envelope by this much (deg) on each side."""


def _window(n: int) -> int:
    """Index where the last third of n samples starts."""
    return (2 * n) // 3


def amplitude_deg(q):
    """(max - min) / 2 of each angle over the last third, deg. q: (n, 4) rad."""
    w = q[_window(q.shape[0]) :]
    return jnp.degrees(w.max(0) - w.min(0)) / 2.0


MIN_REFERENCE_AMPLITUDE_DEG = 1e-6
"""Below this uncontrolled amplitude (a calm sea) a reduction is undefined: NaN."""


def reduction_pct(amp_controlled, amp_none):
    """100 (1 - A_controlled / A_none) per angle, and their mean; NaN where the
    uncontrolled run does not sway (A_none below `MIN_REFERENCE_AMPLITUDE_DEG`)."""
    ok = amp_none > MIN_REFERENCE_AMPLITUDE_DEG
    r = jnp.where(ok, 100.0 * (1.0 - amp_controlled / jnp.where(ok, amp_none, 1.0)), jnp.nan)
    return r, r.mean()


def settling_time(t, q):
    """First time after which theta2 and psi2 stay inside their steady-state envelope.

    The envelope of each is its range over the last third widened by 0.25 deg. Returns
    NaN when the run never settles: when the last third itself is not steady (its
    second half leaves the first half's envelope, widened alike: a growing or drifting
    sway), or when the angles were still outside the envelope as the last third began.
    """
    n = t.shape[0]
    start = _window(n)
    mid = (start + n) // 2
    band = jnp.radians(SETTLING_BAND_DEG)
    s = q[:, 2:]
    lo = s[start:].min(0) - band
    hi = s[start:].max(0) + band
    drifting = jnp.any((s[mid:].min(0) < s[start:mid].min(0) - band) | (s[mid:].max(0) > s[start:mid].max(0) + band))
    outside = jnp.any((s < lo) | (s > hi), axis=1)
    idx = jnp.arange(n)
    last_out = jnp.max(jnp.where(outside, idx, -1))
    settle_idx = last_out + 1
    never = drifting | (settle_idx >= start)
    return jnp.where(never, jnp.nan, t[jnp.minimum(settle_idx, n - 1)])


def saturation_pct(traj, band_lo, band_hi, safe_force):
    """Percentage of samples with a line's command outside its band (`tension`) or an
    operator's command above the safe force (`operator`).

    A detached line (control none) commands zero and is not counted.
    """
    cmd = traj.tension_cmd
    attached = jnp.any(cmd != 0.0, axis=-1)
    tension = attached & jnp.any((cmd < band_lo - 1e-9) | (cmd > band_hi + 1e-9), axis=-1)
    operator = jnp.any(traj.operator_cmd > safe_force + 1e-9, axis=-1)
    dtype = traj.t.dtype  # a boolean mean would be float32
    return 100.0 * tension.astype(dtype).mean(), 100.0 * operator.astype(dtype).mean()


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


def summary(params, traj, none_traj=None) -> dict:
    """The metrics of one run as plain data (the `mtaps simulate --json` object, less
    `schema_version`). `none_traj` is the uncontrolled run for `reduction_pct`."""
    lo, hi = params.taglines.band
    safe = params.operators.safe_force
    amp = amplitude_deg(traj.q)
    sat_t, sat_o = saturation_pct(traj, lo, hi, safe)
    out = {
        "amplitude_deg": dict(zip(ANGLES, map(float, amp))),
    }
    if none_traj is not None:
        red, mean = reduction_pct(amp, amplitude_deg(none_traj.q))
        out["reduction_pct"] = {**dict(zip(ANGLES, map(_none_if_nan, red))), "mean": _none_if_nan(mean)}
    peak_op = np.asarray(traj.operator).max(0)
    out.update(
        settling_time_s=_none_if_nan(settling_time(traj.t, traj.q)),
        projected_area_m2=projected_area(traj),
        peak_tension_N=[float(v) for v in np.asarray(traj.tension).max(0)],
        tension_band_N=[[float(a), float(b)] for a, b in zip(np.asarray(lo), np.asarray(hi))],
        peak_operator_force_N={"in_plane": float(peak_op[0]), "out_of_plane": float(peak_op[1])},
        safe_force_N=float(safe),
        operator_margin_N={
            "in_plane": float(safe - peak_op[0]),
            "out_of_plane": float(safe - peak_op[1]),
        },
        saturation_pct={"tension": float(sat_t), "operator": float(sat_o)},
        min_cable_tension_N=float(np.asarray(traj.cable_tension).min()),
    )
    return out
