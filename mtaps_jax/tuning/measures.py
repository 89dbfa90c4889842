"""What a gain set is worth on a batch: the uncontrolled and from-rest references
(`reference`), the smooth measures the search differentiates (`measures`: the
objective's terms and the constraints, each a log-sum-exp of width
`SMOOTH_MAX_WIDTH` over members and time), the exact law's metrics and their
judgement (`exact_metrics`, `judge`), their compiled forms, and the verification
on members the optimiser never saw (`verify`). docs/tuning.md, "Objective" and
"Constraints"."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis import spectral as _spectral
from ..analysis.batch import chunked_map
from ..analysis.engine import batch_apply, check_engine, samples_in_loop
from ..analysis.operability import outputs as _outputs
from ..analysis.operability import pooled, pooled_moments, series_moments
from ..model.params import PARAMETERS, Params, set_param
from ..model.presets import (
    with_control,
)
from ..model.simulate import SolverConfig, check_status, simulate, simulate_jacfwd
from .problem import TERMS, Problem, Weights, members, nominal, risk_alpha, scenarios

SMOOTH_MAX_WIDTH = 2e-3
"""Width of the constraints' log-sum-exp (in their normalised units: shares of a band's
width, of the safe force, of the static cable tension). It lies above the true maximum
by at most this times log(samples), and by far less where few samples are near it:
conservative."""


def _both(batch: Params, y0, ts, solver: SolverConfig, engine: str | None = None):
    """Each member's two runs (`scenarios`) over 2n lanes on the batch `engine`, a
    member's two side by side (a nested vmap would make the scenarios' axis of 2 the
    arrays' minor one, which XLA's CPU code vectorises over): a `Trajectory` of
    (n, 2, ...)."""
    loop = samples_in_loop(engine)
    return _lanes(lambda p, y: simulate(p, ts, y, solver=solver, throw=False, sample_loop=loop), batch, y0, engine)


def _both_jacfwd(batch: Params, names, x, y0, ts, solver: SolverConfig, tangent_rtol, engine: str | None = None):
    """`_both` at the gains `names` times exp(x) (`with_gains`), with the runs'
    derivatives in x from the forward sensitivity equations, their error held to
    `tangent_rtol` (`simulate_jacfwd`): (the `Trajectory` of (n, 2, ...), its
    derivatives of (d, n, 2, ...), `num_steps` and `status` as float0 zeros, the
    tangents of integers that `jax.jvp` takes)."""
    loop = samples_in_loop(engine)
    traj, tangents = _lanes(lambda p, y: simulate_jacfwd(lambda x: with_gains(p, names, x), x, ts, y, solver=solver,
                                                         sample_loop=loop, tangent_rtol=tangent_rtol),
                            batch, y0, engine)
    tangents = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 2, 0),
                                      dataclasses.replace(tangents, num_steps=None, status=None))
    zero = np.zeros((x.shape[0],) + traj.status.shape, jax.dtypes.float0)
    return traj, dataclasses.replace(tangents, num_steps=zero, status=zero)


def _lanes(run, batch: Params, y0, engine: str | None):
    """`run(params, y0)` on each member's two scenarios, 2n lanes on the batch
    `engine`, the results reshaped to (n, 2, ...)."""
    n = y0.shape[0]
    twice = jax.tree_util.tree_map(lambda x: jnp.repeat(x, 2, axis=0), batch)
    out = batch_apply(lambda a: run(a[0], a[1]), (twice, y0.reshape(2 * n, -1)), engine=engine)
    return jax.tree_util.tree_map(lambda x: x.reshape((n, 2) + x.shape[1:]), out)


def _members_map(f, xs, engine: str | None) -> Any:
    """`f` over the members of `xs` with one member's saved runs in memory at a time
    (`engine="map"`), or `CHUNK` vmapped members at a time (`chunked_map`)."""
    engine = check_engine(engine)
    return chunked_map(f, xs, CHUNK) if engine == "vmap" else batch_apply(f, xs, engine=engine)


# --- the measures ---


class Reference(eqx.Module):
    """The uncontrolled runs of a batch's members, from rest, over the last third."""

    mean_square: jax.Array  # (n, 4) rad^2
    amplitude_deg: jax.Array  # (n, 4)
    ellipse: jax.Array  # (n,) m^2, sqrt det of the tip's horizontal path covariance
    status: jax.Array  # (n,) int, each run's `Trajectory.status` (`_reference` raises unless OK)
    spread: jax.Array  # (n,) m^2, half the trace of the tip's horizontal path covariance

    def floored(self) -> tuple[jax.Array, jax.Array]:
        """The mean squares (n, 4) and ellipses (n,) the sway and area terms divide by:
        each at least `UNDRIVEN_SHARE` of the largest angle's (squared) and of the
        path's spread (`UNDRIVEN_SHARE`)."""
        ms = jnp.maximum(self.mean_square, UNDRIVEN_SHARE**2 * self.mean_square.max(-1, keepdims=True))
        return ms, jnp.maximum(self.ellipse, UNDRIVEN_SHARE * self.spread)


UNDRIVEN_SHARE = 0.1
"""The sway and area terms' references are floored at this share of the largest
angle's uncontrolled amplitude and of the tip path's spread: waves from the beam (90
deg) drive no in-plane sway (theta's uncontrolled amplitude is exactly 0) and leave the
tip's uncontrolled path a line (a zero ellipse), so that a ratio to them is undefined;
the sway the control itself puts into such an angle is measured against a tenth of the
driven angles', a flat path's ellipse against a tenth of its spread. The committed
tables' seas lie far above both floors (their smallest uncontrolled mean square is 7.6
% of the largest, against 1 %; their smallest ellipse 0.43 of the spread, against
0.1), which therefore leave their values unchanged."""


def steady_start(n: int) -> int:
    """Index from which a positioning run's constraints are judged: its last two
    thirds. A sea switched on at t0 with a random phase tilts the crane at once, a
    start-up transient of the simulation, not of the lift (docs/tuning.md)."""
    return _metrics._window(n) // 2


def _ellipse(xy):
    """sqrt det of the covariance of a (m, 2) path: the path ellipse's area over pi."""
    return _path(xy)[0]


def _path(xy):
    """(sqrt det, half the trace) of the covariance of a (m, 2) path, m^2."""
    c = xy - xy.mean(0)
    sxx, syy, sxy = (c[:, 0] ** 2).mean(), (c[:, 1] ** 2).mean(), (c[:, 0] * c[:, 1]).mean()
    return jnp.sqrt(jnp.maximum(sxx * syy - sxy * sxy, 0.0) + 1e-30), 0.5 * (sxx + syy)


def _smax(x):
    return SMOOTH_MAX_WIDTH * jax.nn.logsumexp(jnp.ravel(x) / SMOOTH_MAX_WIDTH)


def reference(batch: Params, ts, solver: SolverConfig, engine: str | None = None) -> Reference:
    """The uncontrolled reference of every member (`Reference`), exact law, on the
    batch `engine`."""
    def one(p):
        tr = simulate(with_control(p, "none"), ts, jnp.zeros(8, ts.dtype), solver=solver, throw=False,
                      sample_loop=samples_in_loop(engine))
        w = _metrics._window(ts.shape[0])
        ellipse, spread = _path(tr.tip[w:, :2])
        return Reference((tr.q[w:] ** 2).mean(0), _metrics.amplitude_deg(tr.q, tr.qd, tr.t), ellipse, tr.status,
                         spread)

    return _members_map(one, batch, engine)


CHUNK = 32
"""Runs vmapped at once inside `jax.lax.map` (memory: a run's saved samples times this)."""


def with_gains(batch: Params, names, x) -> Params:
    """`batch` with its gains `names` multiplied by exp(x): the decision variables are
    the logarithms of the gains over the preset's (which the batch holds)."""
    for k, g in enumerate(names):
        leaf = PARAMETERS[g].get(batch)
        batch = eqx.tree_at(lambda p: PARAMETERS[g].get(p), batch, leaf * jnp.exp(x[k]))
    return batch


SWAY_NORM = (1.0 - 0.96) ** 2
"""The sway and area terms' unit: the mean square ratio (and the path ellipse's, which
scales as an amplitude squared) at a 96 % amplitude reduction, the full-scale ss3
target. Each objective term is about 1 at its target, so that the weights trade
targets, not units (docs/tuning.md, "Objective")."""
SETTLE_NORM_S = 2.0
"""s, full scale (Froude-scaled for the prototype): the settle term's unit, the
settling target."""
SETTLE_LOG_WIDTH = 0.1
"""Width of the smooth settling time's step, in log of the distance over the band
(10 %): a sample at a tenth of the band counts 1e-10 of a sample, so a settled run
accrues no time, and one near the band's edge moves its count smoothly."""
SETTLE_MAX_WIDTH = 0.05
"""Width, in log distance, of the smooth maximum over theta2 and psi2 (within 3.5 %
of the larger)."""


def term_weights(w: Weights) -> tuple[float, float, float, float]:
    """The objective's term weights in `measures`' order (`TERMS`)."""
    return tuple(getattr(w, t) for t in TERMS)


def smooth_settling_time(ts, q, q_rest, band_deg=_metrics.TRANSIENT_BAND_DEG):
    """A smooth surrogate of `analysis.metrics.transient_settling_time` (s): with s(t) in (0, 1)
    a smooth step of whether theta2 or psi2 is outside `band_deg` of the run from
    rest, the time integral of 1 - prod_{t' >= t} (1 - s(t')), which is the last exit
    time exactly when s is 0 or 1. Its tangent moves with the last peaks near the
    band's edge."""
    d = q[:, 2:] - q_rest[:, 2:]
    logd = 0.5 * jnp.log(d * d + 1e-30)
    logdev = SETTLE_MAX_WIDTH * jax.nn.logsumexp(logd / SETTLE_MAX_WIDTH, axis=-1)
    x = (logdev - math.log(math.radians(band_deg))) / SETTLE_LOG_WIDTH
    x = jnp.where(jnp.isfinite(x), x, 1e3)
    inside_after = jnp.exp(-jnp.cumsum(jax.nn.softplus(x)[::-1])[::-1])
    dt = jnp.diff(ts, prepend=ts[0])
    return ((1.0 - inside_after) * dt).sum()


def line_swing(tension, width, enabled):
    """The lines' tension swing per member: the RMS over lines and samples of each
    line's applied tension about its own mean, as a share of the band's width (at most
    0.5, a square wave between the band's ends; a sinusoid across the whole band gives
    0.35). Tensions (n, m, 4) N, each line's band
    width (n, 4) N, enabled (n, 1, 1) or a scalar. K and B move it (the mean tension is Eq. 25's pretension's,
    which they do not): the effort term the sway trades against."""
    dev = (tension - tension.mean(1, keepdims=True)) / width[:, None, :]
    return jnp.sqrt((enabled * dev**2).mean((1, 2)) + SWING_FLOOR)


SWING_FLOOR = 1e-12
"""Added under the swing's square root, so that its tangent stays finite where the
lines do not move (disabled lines, a run at rest); 1e-6 of the band, far below any
controlled run's swing."""


def measures(batch: Params, y0, ts, solver: SolverConfig, ref: Reference, problem: Problem, margin=None,
             terms=None):
    """The objective and the constraints of a batch's members in their two scenarios
    (`y0` of `scenarios`), traced;
    `margin` (3,) is added to the constraints (a back-off's, `Tuner.backoff`), and
    `terms` (4,), traced, replaces the weights of sway, settle, area and effort
    (`Tuner.terms`, which the Pareto sweep varies without recompiling).

    **Returns:** `(values, parts)`: values = [objective, band, operator, slack] (the
    constraints met at <= 0) and parts, the per-member terms and diagnostics.
    """
    traj = _both(batch, y0, ts, solver, problem.search.engine)
    return measures_of(traj, batch, ts, ref, problem, margin, terms)


def measures_of(traj, batch: Params, ts, ref: Reference, problem: Problem, margin=None, terms=None):
    """`measures` from the members' runs `traj` (`_both`'s (n, 2, ...) `Trajectory`)."""
    w = problem.weights
    lim = problem.limits
    n = traj.q.shape[0]
    pos = jax.tree_util.tree_map(lambda x: x[:, 0], traj)
    tra = jax.tree_util.tree_map(lambda x: x[:, 1], traj)
    p = batch
    start = _metrics._window(ts.shape[0])
    angles = jnp.asarray(w.angles) / sum(w.angles)
    ref_ms, ref_ellipse = ref.floored()
    sway = ((pos.q[:, start:] ** 2).mean(1) / ref_ms) @ angles / SWAY_NORM
    settle_s = jax.vmap(lambda a, b: smooth_settling_time(ts, a, b))(tra.q, pos.q)
    settle = settle_s / (SETTLE_NORM_S * problem.time_scale)
    area = jax.vmap(lambda xy: _ellipse(xy))(pos.tip[:, start:, :2]) / ref_ellipse / SWAY_NORM
    lo, hi = p.taglines.band
    width = hi - lo
    on = p.taglines.enabled[:, None, None]
    ops_on = p.operators.enabled[:, None, None]
    safe = p.operators.safe_force[:, None, None]
    swing = line_swing(pos.tension[:, start:], width, on)
    pull = (ops_on * pos.operator / safe).mean((1, 2))
    effort = swing + pull
    tw = term_weights(w) if terms is None else terms
    cost = tw[0] * sway + tw[1] * settle + tw[2] * area + tw[3] * effort
    diverged = ~(jnp.all(jnp.isfinite(pos.q), axis=(1, 2)) & jnp.all(jnp.isfinite(tra.q), axis=(1, 2)))
    cost = jnp.where(diverged | ~jnp.isfinite(cost), DIVERGED_COST, cost)
    alpha = risk_alpha(problem.risk)
    if alpha is None:
        objective = cost.mean()
    else:
        k = max(1, int(math.ceil((1 - alpha) * n)))
        objective = jax.lax.top_k(cost, k)[0].mean()
    steady = slice(steady_start(ts.shape[0]), None)
    clean = lambda e: jnp.where(jnp.isfinite(e), e, DIVERGED_EXCESS)  # noqa: E731
    if lim.exceedance_probability is not None:
        excess = statistical_excess(statistical_moments(pos, batch, ts), lim, jnp.any(ops_on > 0))
        values = jnp.concatenate([objective[None], clean(excess)])
    else:
        cmd = pos.tension_cmd[:, steady]
        band = jnp.where(on > 0, (cmd - (hi - lim.headroom * width)[:, None]) / width[:, None], -1.0)
        operator = jnp.where(ops_on > 0, (pos.operator_cmd[:, steady] - safe) / safe, -1.0)
        static = jax.vmap(_metrics.static_cable_tension)(batch)[:, None, None]
        slack = (lim.slack_fraction * static - traj.cable_tension) / static
        values = jnp.stack([objective, _smax(clean(band)), _smax(clean(operator)), _smax(clean(slack))])
    if margin is not None:
        values = values.at[1:].add(margin)
    parts = {"cost": cost, "sway": sway, "settle": settle, "settle_s": settle_s, "area": area, "effort": effort,
             "diverged": diverged}
    return values, parts


CONSTRAINTS = ("band", "operator", "slack")


# --- the statistical constraints (irregular seas, `Limits.exceedance_probability`) ---

STAT_CHANNELS = 7
"""The statistical constraints' outputs, each normalised as its deterministic
constraint is: the four lines' demands over the band's width, the two operators' pulls
(taut plus demand) over the safe force, the cable's tension over its static tension."""
CHECK_LEVELS = 10
"""Levels per output at which a verification counts crossings (`statistical_verdict`):
the constraint's raise over the calm value halved 0 to 9 times (`check_levels`), so
that some level lies within a few standard deviations of a response 500 times
smaller than its constraint allows."""
CHECK_MIN_COUNT = 50
"""Counted crossings a check level needs: the highest level with at least this many
is checked (its count's 95 % interval then within -26 % / +32 %)."""
CHECK_SLACK = 1.15
"""How far outside the count's own 95 % interval (Garwood) the estimate may lie, as a
factor: the pooled moments' own sampling error over the verification's members."""
BOOTSTRAP = 200
"""Resamples of the verification's members for a probability's 95 % interval."""


def statistical_series(traj, batch: Params):
    """(n, m, `STAT_CHANNELS`) normalised outputs of each member's run (traced)."""
    def one(p, tr):
        w, _ = _outputs(p, tr)
        lo, hi = p.taglines.band
        taut = jnp.stack([p.operators.taut_in, p.operators.taut_out])
        return jnp.concatenate([w[:, 0:4] / (hi - lo), (taut + w[:, 4:6]) / p.operators.safe_force,
                                w[:, 6:7] / _metrics.static_cable_tension(p)], axis=1)

    return jax.vmap(one)(batch, traj)


def statistical_moments(traj, batch: Params, ts):
    """(n, `STAT_CHANNELS`, 5) moments (`analysis.operability.MOMENTS`) of each member's
    normalised outputs (`statistical_series`) over its steady part (`steady_start`)."""
    x = statistical_series(traj, batch)[:, steady_start(ts.shape[0]):]
    rate = jnp.gradient(x, ts[1] - ts[0], axis=1)
    return jax.vmap(series_moments)(x, rate)


def _rates(lim) -> tuple[float, float, float]:
    """The crossing rate (1/s) each line, operator and the cable may have: the
    exposure's target rate -ln(1 - p) / T shared by the four lines and by the two
    operators (a union bound: any of them), the cable's whole."""
    target = -math.log1p(-lim.exceedance_probability) / lim.exposure_s
    return target / 4.0, target / 2.0, target


def statistical_excess(stats, lim, operators_on):
    """The statistical constraints' excesses (3,) in the deterministic ones' units, from
    members' moments `stats` (..., n, 7, 5) pooled over the members (the probability
    over the batch's phases and parameter draws): each line's level crossed at its
    share of the target rate (`_rates`) above its band less the headroom (a share of
    the width), each operator's above the safe force (its share), the cable's level
    crossed downward at the target rate below its slack fraction; met at <= 0. Rice's
    formula with the Hermite correction (`analysis.spectral.hermite_level_for_rate`).
    NumPy or JAX (traced: smooth in the gains)."""
    xp = _spectral.array_namespace(stats)
    mean, c2, rate, skew, kurt = pooled_moments(stats)
    r_line, r_op, r_cable = _rates(lim)
    level = lambda i, r, down=False: _spectral.hermite_level_for_rate(  # noqa: E731
        mean[..., i], c2[..., i], rate[..., i], skew[..., i], kurt[..., i], r, down=down)
    top = (lambda x: _smax(x)) if xp is jnp else (lambda x: np.max(x, axis=-1))
    band = top(level(slice(0, 4), r_line) - (1.0 - lim.headroom))
    operator = xp.where(operators_on, top(level(slice(4, 6), r_op) - 1.0), -1.0)
    slack = lim.slack_fraction - level(6, r_cable, down=True)
    return xp.stack([band, operator, slack], axis=-1)


def _probabilities(stats, lim, headroom_level) -> np.ndarray:
    """(..., 3) probabilities of at least one exceedance of each constraint during the
    exposure from members' moments (..., n, 7, 5) (Poisson crossings; the lines' and
    the operators' rates summed)."""
    mo = pooled(stats)
    levels = np.concatenate([np.full(4, headroom_level), np.ones(2), [lim.slack_fraction]])
    up = _spectral.upcrossing_rate(mo, levels)
    down = _spectral.upcrossing_rate(mo, levels, down=True)
    rates = np.stack([up[..., 0:4].sum(-1), up[..., 4:6].sum(-1), down[..., 6]], axis=-1)
    return _spectral.exceedance_probability(rates, lim.exposure_s)


def check_levels(lim) -> np.ndarray:
    """(7, `CHECK_LEVELS`) normalised levels of the crossing check, increasing
    towards each constraint's level: the lines' and operators' raises above their
    minimum (taut) and the cable's drop below its static tension, each the
    constraint's halved 9 to 0 times."""
    k = 2.0 ** -np.arange(CHECK_LEVELS)[::-1]
    return np.concatenate([np.tile(k * (1.0 - lim.headroom), (4, 1)), np.tile(k, (2, 1)),
                           (1.0 - k * (1.0 - lim.slack_fraction))[None]])


def statistical_verdict(stats, counts, lim, duration_s: float, seed: int = 0) -> dict:
    """A verification's statistical judgement from its members' moments `stats` (n, 7,
    5) and crossings `counts` (n, 7, `CHECK_LEVELS`) at `check_levels` over their
    steady `duration_s` each: each constraint's probability over the exposure with its
    95 % interval (`BOOTSTRAP` resamples of the members), its excess (`statistical_excess`),
    and the crossing check: at each output's highest level with `CHECK_MIN_COUNT`
    crossings or more, the counted crossings against the pooled estimate (within the
    count's Garwood interval widened by `CHECK_SLACK`); `checks_ok` None where no
    output crossed any level that often (nothing to check)."""
    stats, counts = np.asarray(stats, float), np.asarray(counts)
    n = stats.shape[0]
    rng = np.random.default_rng([seed, 7])
    p = _probabilities(stats, lim, 1.0 - lim.headroom)
    boot = _probabilities(stats[rng.integers(0, n, (BOOTSTRAP, n))], lim, 1.0 - lim.headroom)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    mo = pooled(stats)
    levels = check_levels(lim)
    checks = []
    for i in range(STAT_CHANNELS):
        total = counts[:, i].sum(0)
        ok = np.flatnonzero(total >= CHECK_MIN_COUNT)
        if not ok.size or not mo.m0[i] > 0:
            continue
        k = int(ok[-1])
        lv = np.full(STAT_CHANNELS, levels[i, k])
        rate = _spectral.upcrossing_rate(mo, lv, down=(i == 6))[i]
        estimate = float(rate) * n * duration_s
        a, b = _spectral.crossing_interval(int(total[k]), 1.0)
        checks.append({"output": STAT_NAMES[i], "level": float(levels[i, k]), "counted": int(total[k]),
                       "estimated": estimate, "ok": bool(a / CHECK_SLACK <= estimate <= b * CHECK_SLACK)})
    return {
        "probability": dict(zip(CONSTRAINTS, map(float, p))),
        "probability_ci": {c: [float(x), float(y)] for c, x, y in zip(CONSTRAINTS, lo, hi)},
        "excess": dict(zip(CONSTRAINTS, map(float, statistical_excess(stats, lim, bool(mo.m0[4:6].max() > 0))))),
        "exceedance_probability": lim.exceedance_probability,
        "exposure_s": lim.exposure_s,
        "checks": checks,
        "checks_ok": all(c["ok"] for c in checks) if checks else None,
    }


STAT_NAMES = ("line_F", "line_N", "line_S", "line_K", "operator_in", "operator_out", "cable")
STOP_DEG = _metrics.MAX_PSI_DEG
"""deg: a tuning or verification run whose angle leaves +-this has diverged (beyond the
model's validity); it stops there (`SolverConfig.stop_deg`), so that it costs no more
steps than its batch's stable runs."""
DIVERGED_COST = 1e3
"""A diverged member's cost: above any stable member's (0 to about 3), finite, so that
the mean and the screen's ranking stay defined; its tangent is zero."""
DIVERGED_EXCESS = 1.0
"""A diverged member's constraint excess at each non-finite sample: a whole band, safe
force or static tension over, so that it counts as violated."""


# --- the exact-law verification ---


def exact_metrics(batch: Params, y0, ts, solver: SolverConfig, ref: Reference, problem: Problem) -> dict:
    """Per member, on the exact law: amplitudes and reductions (deg, %), the transient's
    settling (s, inf when not within the run), the tip's path ellipse against the
    uncontrolled one, peak commanded and applied tensions and their headroom to the
    band less its headroom (N), the operators' peak command and margin (N), the
    cable's minimum over both scenarios against its static tension, and the shares
    of time the transient's commands spend outside the band or above the safe force."""
    lim = problem.limits
    loop = samples_in_loop(problem.search.engine)

    def one(p, y):
        yp, yt = y
        pos = simulate(p, ts, yp, solver=solver, throw=False, sample_loop=loop)
        tra = simulate(p, ts, yt, solver=solver, throw=False, sample_loop=loop)
        start = _metrics._window(ts.shape[0])
        amp = _metrics.amplitude_deg(pos.q, pos.qd, pos.t)
        settle = _metrics.transient_settling_time(ts, tra.q, pos.q)
        lo, hi = p.taglines.band
        width = hi - lo
        upper = hi - lim.headroom * width
        on = p.taglines.enabled > 0
        ops_on = p.operators.enabled > 0
        safe = p.operators.safe_force
        steady = steady_start(ts.shape[0])
        peak_cmd = pos.tension_cmd[steady:].max(0)
        op_cmd = pos.operator_cmd[steady:].max(0)
        static = _metrics.static_cable_tension(p)
        sat_t, sat_o = _metrics.saturation_pct(tra, p)
        return {
            "amplitude_deg": amp,
            "mean_square": (pos.q[start:] ** 2).mean(0),
            "transient_settling_s": jnp.where(jnp.isnan(settle), jnp.inf, settle),
            "ellipse": _ellipse(pos.tip[start:, :2]),
            "peak_tension_cmd_N": peak_cmd,
            "peak_tension_N": pos.tension.max(0),
            "tension_margin_N": jnp.where(on, upper - peak_cmd, jnp.inf),
            "peak_operator_cmd_N": op_cmd,
            "operator_margin_N": jnp.where(ops_on, safe - op_cmd, jnp.inf),
            "min_cable_ratio": jnp.minimum(pos.cable_tension.min(), tra.cable_tension.min()) / static,
            "transient_band_pct": sat_t,
            "transient_operator_pct": sat_o,
            "saturation_tension_pct": _metrics.saturation_pct(pos, p)[0],
            "diverged": ~(jnp.all(jnp.isfinite(pos.q)) & jnp.all(jnp.isfinite(tra.q))),
            **(statistical(p, pos) if lim.exceedance_probability is not None else {}),
        }

    def statistical(p, pos):
        one_member = lambda tree: jax.tree_util.tree_map(lambda x: x[None], tree)  # noqa: E731
        x = statistical_series(one_member(pos), one_member(p))[0, steady_start(ts.shape[0]):]
        rate = jnp.gradient(x, ts[1] - ts[0], axis=0)
        levels = jnp.asarray(check_levels(lim))  # (7, k)
        sign = jnp.ones(STAT_CHANNELS).at[6].set(-1.0)[:, None, None]  # the cable crosses downward
        a, b = (sign * x[:-1].T[:, None, :], sign * x[1:].T[:, None, :])
        lv = sign * levels[:, :, None]
        counts = jnp.sum((a <= lv) & (b > lv), axis=-1)
        return {"stat_moments": series_moments(x, rate), "stat_counts": counts}

    out = _members_map(lambda a: one(*a), (batch, y0), problem.search.engine)
    # an angle the sea does not drive has no reduction (NaN), the mean is over those it drives
    out["reduction_pct"], out["reduction_mean_pct"] = _metrics.reduction_pct(out["amplitude_deg"], ref.amplitude_deg)
    out["area_ratio"] = out["ellipse"] / ref.floored()[1]
    out["slack_margin"] = out["min_cable_ratio"] - lim.slack_fraction
    return out


def judge(m: dict) -> dict:
    """Which constraints the exact metrics `m` (host arrays, per member) violate, and
    in how many members: {constraint: count}; under the statistical constraints
    (`m["statistics"]`, `statistical_verdict`), a constraint whose probability over
    the exposure exceeds the target counts 1."""
    ok = ~m["diverged"]
    if "statistics" in m:
        st = m["statistics"]
        over = {c: int(st["probability"][c] > st["exceedance_probability"]) for c in CONSTRAINTS}
        return {"diverged": int(np.count_nonzero(m["diverged"])), **over}
    return {
        "diverged": int(np.count_nonzero(m["diverged"])),
        "band": int(np.count_nonzero(ok & (np.min(m["tension_margin_N"], axis=-1) < 0))),
        "operator": int(np.count_nonzero(ok & (np.min(m["operator_margin_N"], axis=-1) < 0))),
        "slack": int(np.count_nonzero(ok & (m["slack_margin"] < 0))),
    }


# --- the search ---


SCREEN_CHUNK = 8
"""Gain sets of the screen vmapped at once (times the screen's runs each)."""


TANGENT_RTOL = 1e-4
"""The refinement's tangents' relative tolerance (`simulate_jacfwd`; the state keeps
the tuning rtol). Forward mode through the solver leaves the tangents' error
uncontrolled, and on the full-scale robust batch its gradient of the objective
was [-0.021, -0.067] in (log K, log B) against central differences' [0.080,
-0.169]: the settling term's derivative, off in the recovery's first seconds
where the rate-limited winches act. Under this tolerance it is [0.081, -0.168], at
1.1 to 1.4 times the plain forward mode's time (2.9 against 2.1 to 2.7 s); 1e-3
gave [0.096, -0.183] (docs/performance.md, "Derivatives with their error
controlled")."""


@functools.partial(jit, static_argnames=("names", "problem"))
def _value_and_jacobian(x, batch, y0, ts, solver, tangent_rtol, ref, margin, terms, names, problem):
    """The smooth law's values (`measures`) and their Jacobian in x: the runs'
    derivatives from the sensitivity equations (`_both_jacfwd`), carried through
    the measures by forward mode."""
    smooth = dataclasses.replace(batch, smooth=True)
    traj, tangents = _both_jacfwd(smooth, names, x, y0, ts, solver, tangent_rtol, problem.search.engine)
    f = lambda tr, x: measures_of(tr, with_gains(smooth, names, x), ts, ref, problem, margin, terms)  # noqa: E731
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    values, dv, parts = jax.vmap(lambda t, v: jax.jvp(f, (traj, x), (t, v), has_aux=True),
                                 out_axes=(None, 0, None))(tangents, basis)
    return (values, parts), dv.T


@functools.partial(jit, static_argnames=("names", "problem"))
def _exact_values(xs, batch, y0, ts, solver, ref, margin, terms, names, problem):
    """The exact law's values (`measures`) at each row of xs (m, d). On independent
    solves (`engine="map"`) the m gain sets' members run as one batch (m n members,
    2 m n runs, each taking its own steps) and each set's measures are read from its
    members' runs; vmapped, `SCREEN_CHUNK` sets at a time (docs/tuning.md, "The batch
    engine")."""
    if check_engine(problem.search.engine) == "vmap":
        f = lambda x: measures(with_gains(batch, names, x), y0, ts, solver, ref, problem, margin, terms)[0]  # noqa: E731
        return jax.lax.map(f, xs, batch_size=SCREEN_CHUNK)
    m, n = xs.shape[0], y0.shape[0]
    per_set = jax.vmap(lambda x: with_gains(batch, names, x))(xs)  # every leaf (m, n, ...)
    flat = lambda tree: jax.tree_util.tree_map(lambda a: a.reshape((m * n,) + a.shape[2:]), tree)  # noqa: E731
    y0s = jnp.broadcast_to(y0, (m,) + y0.shape)
    traj = _both(flat(per_set), flat(y0s), ts, solver, problem.search.engine)
    sets = jax.tree_util.tree_map(lambda a: a.reshape((m, n) + a.shape[1:]), traj)
    f = lambda tr, b: measures_of(tr, b, ts, ref, problem, margin, terms)[0]  # noqa: E731
    return jax.vmap(f)(sets, per_set)


_reference_jit = jit(reference, static_argnames=("engine",))


def _reference(batch: Params, ts, solver: SolverConfig, engine: str | None = None) -> Reference:
    """`reference`, compiled, with a failed uncontrolled run raised on the host
    (`check_status`): the tuner's measures are ratios to these runs."""
    ref = _reference_jit(batch, ts, solver, engine=engine)
    check_status(ref.status, "uncontrolled reference run")
    return ref


_exact_metrics = jit(exact_metrics, static_argnames=("problem",))


def verify(problem: Problem, sea: str, control: str, gains: dict, m2: float | None = None, *, real: bool = True,
           ideal: bool = True):
    """The exact law on `problem.verify_members` members the optimiser never saw
    (stream 1), over `problem.check_duration` on the metrics' grid: per-member metrics
    (`exact_metrics`) with the tuning winch (`real`) and beside them with the ideal
    winch (`ideal`), both against one uncontrolled reference (which has no winch to
    lag, nor gains: `verification_reference`).

    The members run on the tune's batch engine (`search.engine`): as independent
    solves split over the devices (the CPU's default), or vmapped `CHUNK` at a time on
    one device, whose kernels over 12,000 and more samples a run XLA splits over the
    CPU's cores (docs/performance.md, "Batches across the CPU's cores").

    **Returns:** `(real, ideal)`, two dicts of host arrays (None where not asked)."""
    base = nominal(problem, sea, control, gains, m2)
    rate, _ = _metrics.metric_rate(base)
    ts = _metrics.metric_times(problem.check_duration, rate)
    solver = SolverConfig(stop_deg=STOP_DEG)
    ref = verification_reference(problem, sea, m2, rate)
    out = []
    for p, asked in ((base, real), (set_param(set_param(base, "winch_rate", 0.0), "winch_tau", 0.0), ideal)):
        if not asked:
            out.append(None)
            continue
        batch = members(p, problem, problem.verify_members, 1, sea, problem.check_duration)
        y0 = scenarios(batch, problem)
        traced = problem.traced_for(sea)
        m = jax.tree_util.tree_map(np.asarray, _exact_metrics(batch, y0, ts, solver, ref, problem=traced))
        if traced.limits.exceedance_probability is not None:
            ok = ~m["diverged"]
            steady = (ts.shape[0] - steady_start(ts.shape[0]) - 1) * float(ts[1] - ts[0])
            m["statistics"] = statistical_verdict(m.pop("stat_moments")[ok], m.pop("stat_counts")[ok], traced.limits,
                                                  steady, problem.seed)
        out.append(m)
    return tuple(out)


@functools.lru_cache(maxsize=8)
def verification_reference(problem: Problem, sea: str, m2: float | None, rate: float) -> Reference:
    """The uncontrolled runs of the verification members (`verify`) on the metrics'
    grid at `rate` Hz, computed once per (problem, sea, m2, rate): the members' draws
    do not depend on the gains or the control, and the uncontrolled law ignores both
    (the presets' MTAPS and HMCLM variants differ in nothing else), so the
    verifications of a sea's rows (each back-off's, the ideal winch's, the MTAPS and
    HMCLM rows') share one (tests/test_tuning.py holds it equal, bit for bit, to one
    drawn around other gains and another control)."""
    base = nominal(problem, sea, "none", None, m2)
    ts = _metrics.metric_times(problem.check_duration, rate)
    batch = members(base, problem, problem.verify_members, 1, sea, problem.check_duration)
    return _reference(batch, ts, SolverConfig(), problem.search.engine)  # on one device, as `verify`
