"""Operability: the limiting significant wave height of a lift (DNV-ST-N001's OP_LIM)
for each peak period and heading, where every criterion holds during the lift's
exposure: the probability that a tagline is commanded over its band, that an operator
is asked for more than the safe force, or that the hoist cable goes slack, each at most
a target probability; and the most probable largest sway within a limit.

**How a cell is judged** (docs/operability.md). The lift is simulated from rest through
the exposure (plus `Criteria.transient_s`, left out of the statistics) in JONSWAP seas
through the ship's RAOs, several realisations (seeds) per cell. The seeds are common
random numbers across Hs: a realisation's motion is linear in Hs, so each seed's
unit-height motion is tabulated once and scaled (`_batch_moments`), and a cell's
criteria change smoothly with Hs. Each run is reduced, inside the compiled solve, to
the first four moments of each output of `analysis.spectral.OUTPUTS` and the variance
of its rate (`run_moments`): the lines' and operators' demands before the ramp (a
command exceeds a level above its minimum exactly when its demand does), the cable's
tension and the four angles. The moments pooled over the seeds give each criterion
through Rice's formula with Winterstein's Hermite correction for a non-Gaussian
output (`analysis.spectral.upcrossing_rate`, `assess`): the exposure's rare events
extrapolated from the run's own statistics, where a finite batch would count none.

**How the limit is found** (`cell_limit`). The criteria are evaluated at heights
doubling up to the steepness envelope (`sea.waves.steepness_limit`, `scan_heights`),
all seeds at once;
the first failing height brackets the limit, which bisection refines, for the pooled
seeds and, to give its confidence interval, for each seed alone. A cell that passes
again above a failing height is reported as not monotone (its first limit is kept).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from scipy import stats as _stats

from .._errors import ParameterError
from .._xla import jit
from ..model.control import operator_demands, tagline_demands
from ..model.dynamics import fixed
from ..model.params import Params, set_params
from ..model.simulate import OK, SolverConfig, simulate
from ..sea import states as _states
from ..sea.motion import TabulatedMotion
from ..sea.waves import BAND, HARMONICS, Jonswap, steepness_limit
from . import spectral
from .engine import batch_apply, samples_in_loop
from .linear import fastest_mode_hz
from .metrics import SLACK_FRACTION, static_cable_tension

EXPOSURE_S = 1800.0
"""s, the lift's exposure by default: 30 min, the positioning phase plus contingency."""
EXCEEDANCE_PROBABILITY = 0.01
"""The largest probability of at least one exceedance of a constraint during the
exposure, by default: 1 %."""
SWAY_LIMIT_DEG = 1.2
"""deg, the most probable largest |angle| allowed during the exposure, by default: the
sway the paper reports the MTAPS holding the payload within while it is positioned
(+-1.2 deg, Figs. 4, 6 and 11), the range it treats as precise positioning. A lift
with its own tolerance sets its own (`--sway-limit-deg`)."""
HEADROOM = 0.05
"""A line's constraint level: the top of its band less this share of the band's
width, as the tuner's (`tuning.problem.Limits.headroom`)."""
TRANSIENT_S = 60.0
"""s simulated before the exposure and left out of its statistics: the start from rest
in a sea already running. The controlled loop settles in seconds; the uncontrolled
pendulum's response to the sea's onset, measured on `full-scale` at Tp 10 s, heading
120 deg, scatters its quarter-hour standard deviations by no more than the
realisations do."""
GAMMA = 3.3
"""The chart's JONSWAP peak enhancement: the mean of the JONSWAP experiment's spectra (Hasselmann et al.
1973), the usual default."""
SEEDS = 6
"""Realisations per cell by default: one 30 min realisation's standard deviation
scatters by 10 to 15 % between seeds, so the pooled limit's by about 5 %."""
HS_GRID = 6
"""Heights of the first scan, each twice the one below, up to the steepness envelope
(`scan_heights`): a limit anywhere from 1/32 of the envelope up is bracketed within
a factor of 2."""
BISECTIONS = 6
"""Halvings of the bracket after the scan: the limit within 1/64 of its bracket's
lower end (1.6 %), or of the lowest height where even that fails."""
SAMPLES_PER_PERIOD = 16
"""Samples per period of the sea's fastest harmonic (`sea.waves.BAND`'s top) and of the
closed loop's fastest mode, at least, for the runs' statistics: moments need the
periods resolved, not the law's switches (which the metrics' grid is set for); 10 Hz
at full scale for Tp 8 s."""
CRITERIA = ("lines", "operators", "cable_slack", "sway")
"""The criteria, in the order a tie names them."""
LINEAR_AGREEMENT = 0.1
"""The linear loop's limit agrees with the runs' within this share (or within the
runs' 95 % interval): the loop leaves out the angles' curvature, the lines'
saturation and the rectified halves' fluctuation, and a limit's runs scatter by a few
per cent; the full-scale chart's cells agree within 7 % (docs/operability.md)."""
STEEPNESS = "steepness"
"""The limiting criterion of a cell that is operable up to the steepness envelope."""
SOLVE = "solve"
"""The limiting criterion of a cell whose runs fail to solve below any criterion's
limit: beyond the model."""
SCHEDULE = "schedule"
"""The limiting criterion of a cell operable up to the top of its control's gain
schedule (`chart`'s `schedules`), above which the schedule gives no gains."""


@dataclasses.dataclass(frozen=True)
class Criteria:
    """What a lift must meet during its exposure (module docstring): `exposure_s` (s),
    `exceedance_probability` (of each constraint: a line over its band less
    `headroom` of its width, an operator over the safe force, the cable below
    `slack_fraction` of its static tension), `sway_limit_deg` (the most probable
    largest |angle|, deg), and `transient_s` (s simulated before the exposure)."""

    exposure_s: float = EXPOSURE_S
    exceedance_probability: float = EXCEEDANCE_PROBABILITY
    sway_limit_deg: float = SWAY_LIMIT_DEG
    headroom: float = HEADROOM
    slack_fraction: float = SLACK_FRACTION
    transient_s: float = TRANSIENT_S

    def __post_init__(self):
        checks = (
            ("exposure_s", self.exposure_s, 1.0, 24 * 3600.0, "s (a lift's exposure: 30 min by default, at most a day)"),
            ("exceedance_probability", self.exceedance_probability, 1e-9, 0.5, "(1 % by default)"),
            ("sway_limit_deg", self.sway_limit_deg, 1e-3, 45.0, "deg (1.2 by default)"),
            ("headroom", self.headroom, 0.0, 0.9, "of the band's width (0.05 by default)"),
            ("slack_fraction", self.slack_fraction, 0.0, 0.9, "of the static tension (0.1 by default)"),
            ("transient_s", self.transient_s, 0.0, 3600.0, "s (60 by default)"),
        )
        for name, v, lo, hi, unit in checks:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"{name} = {v!r}: give a number in [{lo:g}, {hi:g}] {unit}")

    @property
    def target_rate(self) -> float:
        """1/s, the crossing rate whose Poisson probability over the exposure is the
        target: -ln(1 - p) / T."""
        return -math.log1p(-self.exceedance_probability) / self.exposure_s


@dataclasses.dataclass(frozen=True)
class Levels:
    """A cell's constraint levels, from its parameters (`levels`): each line's raise
    above its minimum that its constraint allows (4,) N, each operator's pull above
    taut (2,) N, and the cable's slack tension N."""

    lines: np.ndarray
    operators: np.ndarray
    slack: float


def levels(params: Params, criteria: Criteria) -> Levels:
    """The constraint levels of concrete `params` (`Levels`)."""
    lo, hi = (np.asarray(b, dtype=float) for b in params.taglines.band)
    ops = params.operators
    taut = np.array([float(ops.taut_in), float(ops.taut_out)])
    return Levels(lines=(hi - lo) * (1.0 - criteria.headroom),
                  operators=np.maximum(float(ops.safe_force) - taut, 0.0),
                  slack=criteria.slack_fraction * float(static_cable_tension(params)))


# ---- one run's moments, compiled ------------------------------------------------------

MOMENTS = ("mean", "c2", "c3", "c4", "rate_var")
"""Each output's per-run statistics (`run_moments`): its mean, second to fourth
central moments and the variance of its rate, SI units."""


def outputs(params: Params, traj):
    """(n, 11) outputs (`analysis.spectral.OUTPUTS`) of a trajectory and (n, 4) the
    angles' rates."""
    fx = fixed(params)
    outlets = [fx.outlets[i] for i in range(4)]

    def at(aspd, q, qd):
        qs, qds = [q[i] for i in range(4)], [qd[i] for i in range(4)]
        lines = tagline_demands(params.taglines, outlets, aspd, qs, qds)
        ops = operator_demands(params.operators, qds, params.bodies.m2, params.g)
        return jnp.stack([*lines, *ops])

    demands = jax.vmap(at)(traj.aspd, traj.q, traj.qd)
    return jnp.concatenate([demands, traj.cable_tension[:, None], traj.q], axis=1), traj.qd


def run_moments(params: Params, ts, solver: SolverConfig, start: int, sample_loop: bool = False):
    """One run's statistics (`MOMENTS`, (11, 5)) over its samples from index `start` on
    (the transient left out), and its solve's status. The rates of the demands and
    the cable's tension are central differences on the uniform grid `ts` (their
    error (w h)^2 / 6 is 3e-3 of the rate for a 3 s period at 40 Hz); the angles'
    are the solver's."""
    traj = simulate(params, ts, solver=solver, throw=False, sample_loop=sample_loop)
    w, qd = outputs(params, traj)
    w = w[start:]
    h = ts[1] - ts[0]
    rate = jnp.asarray(jnp.gradient(w, h, axis=0)).at[:, 7:].set(qd[start:])
    return series_moments(w, rate), traj.status


def _scaled(params: Params, scale):
    """`params` with its tabulated sea scaled by `scale` (a height ratio: the motion is
    linear in Hs)."""
    sea = cast(TabulatedMotion, params.sea)
    return eqx.tree_at(lambda p: p.sea.table, params, sea.table * scale)


@functools.partial(jit, static_argnames=("start", "engine", "mesh"))
def _batch_moments(batch: Params, scale, ts, solver: SolverConfig, start: int, engine: str, mesh: Mesh | None):
    loop = samples_in_loop(engine)
    return batch_apply(lambda a: run_moments(_scaled(a[0], a[1]), ts, solver, start, loop), (batch, scale),
                       engine=engine, mesh=mesh)


# ---- pooled statistics and the criteria -------------------------------------------------

def pooled_moments(stats):
    """(mean, c2, rate_var, skewness, excess_kurtosis), each (..., outputs), of runs
    pooled as one record: `stats` (..., runs, outputs, 5), `MOMENTS`, runs of equal
    length; each run's central moments moved to the pooled mean and averaged. NumPy or
    JAX (the tuner's constraints pool a batch's members in its trace)."""
    xp = spectral.array_namespace(stats)
    s = xp.asarray(stats, dtype=float)
    mu, c2r, c3r, c4r = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
    m = mu.mean(-2)
    d = mu - m[..., None, :]
    c2 = (c2r + d**2).mean(-2)
    c3 = (c3r + 3 * d * c2r + d**3).mean(-2)
    c4 = (c4r + 4 * d * c3r + 6 * d**2 * c2r + d**4).mean(-2)
    rate = s[..., 4].mean(-2)
    safe = xp.where(c2 > 0, c2, 1.0)
    skew = xp.where(c2 > 0, c3 / safe**1.5, 0.0)
    kurt = xp.where(c2 > 0, c4 / safe**2 - 3.0, 0.0)
    return m, c2, rate, skew, kurt


def pooled(stats) -> spectral.Moments:
    """The moments of runs pooled as one record (`pooled_moments`; `stats` (..., runs,
    outputs, 5), `MOMENTS`), with the skewness and excess kurtosis for the Hermite
    model (`m4` is not estimated: NaN), host arrays."""
    m, c2, rate, skew, kurt = (np.asarray(x) for x in pooled_moments(np.asarray(stats, dtype=float)))
    return spectral.Moments(m, c2, rate, np.full_like(m, np.nan), skew, kurt)


def series_moments(w, rate):
    """`MOMENTS` (outputs, 5) of sampled series `w` (n, outputs) with their rates `rate`
    (n, outputs): mean, second to fourth central moments, the rate's variance."""
    mean = w.mean(0)
    d = w - mean
    r = rate - rate.mean(0)
    return jnp.stack([mean, (d**2).mean(0), (d**3).mean(0), (d**4).mean(0), (r**2).mean(0)], axis=1)


def _level_for_rate(moments: spectral.Moments, index, target_rate: float) -> np.ndarray:
    """Per output of `index`, the level a > 0 whose two-sided crossing rate, of a and
    of -a, is `target_rate`: the most probable largest |output| over 1 / target_rate
    when the target is one crossing. Bisection on [0, |mean| + 13 std]."""
    pick = lambda f: None if f is None else np.asarray(f)[index]  # noqa: E731
    mo = spectral.Moments(np.asarray(moments.mean)[index], np.asarray(moments.m0)[index],
                          np.asarray(moments.m2)[index], np.asarray(moments.m4)[index], pick(moments.skewness),
                          pick(moments.excess_kurtosis))
    lo = np.zeros_like(mo.mean)
    hi = np.abs(mo.mean) + 13.0 * np.sqrt(mo.m0) + 1e-30
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        rate = spectral.upcrossing_rate(mo, mid) + spectral.upcrossing_rate(mo, -mid, down=True)
        above = rate > target_rate
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    return 0.5 * (lo + hi)


def assess(moments: spectral.Moments, lv: Levels, criteria: Criteria) -> dict:
    """Each criterion's value and whether it holds, from pooled moments
    (`analysis.spectral.Moments`, with or without the Hermite terms): the lines', the
    operators' and the cable's probabilities of at least one exceedance during the
    exposure (the lines' and operators' rates summed: any of them), and the most
    probable largest |angle| over it (deg; the level crossed, up or down, once per
    exposure)."""
    T = criteria.exposure_s
    S = spectral
    level = np.zeros(len(S.OUTPUTS))
    level[S.LINES] = lv.lines
    level[S.OPERATORS] = lv.operators
    up = S.upcrossing_rate(moments, level)
    slack = float(S.upcrossing_rate(moments, np.full(len(S.OUTPUTS), lv.slack), down=True)[S.CABLE])
    sway = np.degrees(_level_for_rate(moments, S.ANGLES, 1.0 / T))
    p = criteria.exceedance_probability
    out = {
        "lines": float(S.exceedance_probability(np.sum(up[S.LINES]), T)),
        "operators": float(S.exceedance_probability(np.sum(up[S.OPERATORS]), T)),
        "cable_slack": float(S.exceedance_probability(slack, T)),
        "sway": float(np.max(sway)),
    }
    holds = {k: out[k] <= p for k in ("lines", "operators", "cable_slack")}
    holds["sway"] = out["sway"] <= criteria.sway_limit_deg
    return {"values": out, "holds": holds, "sway_deg": [float(x) for x in sway]}


def failing(result: dict) -> str | None:
    """The first criterion (`CRITERIA` order) an `assess` result fails, or None; a
    result without values (a failed solve) fails `SOLVE`."""
    if result is None:
        return SOLVE
    return next((c for c in CRITERIA if not result["holds"][c]), None)


# ---- the limit ---------------------------------------------------------------------------

def bisect_limits(holds, lo, hi, steps: int):
    """Per track, the largest value in [lo, hi] (arrays, one per track) that `holds`
    where lo holds and hi fails: `steps` halvings, `holds(x)` called with one value
    per track and returning one bool per track. Returns (lo, hi) after the halvings:
    the limit lies between them."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(holds(mid), dtype=bool)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return lo, hi


@dataclasses.dataclass(frozen=True)
class CellLimit:
    """A cell's limiting Hs (m) for the pooled seeds, its 95 % interval from the seeds'
    own limits (Student's t over `per_seed`), the criterion that limits it (one of
    `CRITERIA`, `STEEPNESS` when the envelope does, `SOLVE`), the criteria's values at
    the limit, `monotone` (false when the scan found the cell passing again above a
    failing height) and the envelope's height."""

    hs_limit: float
    ci: tuple[float, float]
    per_seed: tuple[float, ...]
    criterion: str
    at_limit: dict
    monotone: bool
    envelope: float
    scan: tuple[tuple[float, str | None], ...]

    @property
    def ci_half_width(self) -> float:
        return 0.5 * (self.ci[1] - self.ci[0])


def _verdicts(stats, status, lv, criteria, groups):
    """`assess` results of each group of runs (a list of index arrays), None where any
    run of the group failed to solve."""
    out = []
    for g in groups:
        out.append(None if np.any(status[g] != OK) else assess(pooled(stats[g]), lv, criteria))
    return out


def scan_heights(envelope: float, grid: int = HS_GRID) -> np.ndarray:
    """m, the scan's heights: the envelope's height halved `grid` - 1 times, then
    doubling up to it (`HS_GRID`)."""
    return envelope * 2.0 ** np.arange(1 - grid, 1, dtype=float)


def cell_limit(evaluate, seeds: int, envelope: float, lv: Levels, criteria: Criteria, *,
               grid: int = HS_GRID, steps: int = BISECTIONS, confidence: float = 0.95,
               envelope_criterion: str = STEEPNESS) -> CellLimit:
    """The limiting Hs of one cell (module docstring). `evaluate(seed_index, hs)`, two
    (k,) arrays, returns the runs' `MOMENTS` (k, 11, 5) and status (k,) as NumPy
    arrays; it is called once for the scan (`grid` heights x `seeds`) and once per
    halving (2 `seeds` runs: the pooled track's height for every seed, and each seed's
    own). A cell operable up to `envelope` is limited by `envelope_criterion`."""
    if envelope <= 0.0:
        return CellLimit(0.0, (0.0, 0.0), (0.0,) * seeds, envelope_criterion, {}, True, 0.0, ())
    heights = scan_heights(envelope, grid)
    idx = np.repeat(np.arange(seeds), grid)
    hs = np.tile(heights, seeds)
    stats, status = evaluate(idx, hs)
    at = lambda s, k: np.flatnonzero((idx == s) & (hs == heights[k]))  # noqa: E731
    pooled_scan = _verdicts(stats, status, lv, criteria, [np.flatnonzero(hs == h) for h in heights])
    seed_scan = [_verdicts(stats, status, lv, criteria, [at(s, k) for k in range(grid)]) for s in range(seeds)]
    fails = [failing(r) for r in pooled_scan]
    first = next((k for k, f in enumerate(fails) if f is not None), None)
    monotone = first is None or all(f is not None for f in fails[first:])
    scan = tuple((float(h), f) for h, f in zip(heights, fails))

    def bracket(verdicts):
        k = next((j for j, r in enumerate(verdicts) if failing(r) is not None), None)
        return (envelope, envelope) if k is None else ((heights[k - 1] if k else 0.0), heights[k])

    tracks = [bracket(pooled_scan)] + [bracket(v) for v in seed_scan]
    lo = np.array([t[0] for t in tracks])
    hi = np.array([t[1] for t in tracks])
    open_ = hi > lo
    seen = {float(h): r for h, r in zip(heights, pooled_scan)}  # the pooled track's verdicts by height

    def holds(mid):
        x = np.where(open_, mid, lo)
        run_idx = np.concatenate([np.arange(seeds), np.arange(seeds)])
        run_hs = np.concatenate([np.full(seeds, x[0]), x[1:]])
        st, ss = evaluate(run_idx, run_hs)
        verdicts = _verdicts(st, ss, lv, criteria, [np.arange(seeds)] + [[seeds + s] for s in range(seeds)])
        seen[float(x[0])] = verdicts[0]
        return np.array([failing(v) is None for v in verdicts]) | ~open_

    if np.any(open_) and steps:
        lo, hi = bisect_limits(holds, lo, hi, steps)
    limit = float(lo[0])
    criterion = envelope_criterion if not open_[0] else (failing(seen[float(hi[0])]) or SOLVE)  # hi fails: never None
    at_limit = seen.get(limit)
    per_seed = tuple(float(v) for v in lo[1:])
    if seeds > 1:
        sd = float(np.std(per_seed, ddof=1))
        half = float(_stats.t.ppf(0.5 + confidence / 2, seeds - 1)) * sd / math.sqrt(seeds)
    else:
        half = float("nan")
    ci = (max(0.0, limit - half), min(envelope, limit + half))
    return CellLimit(limit, ci, per_seed, criterion, at_limit or {}, monotone, float(envelope), scan)


# ---- a chart ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell of a chart: its control's name, peak period (s) and heading (deg), and
    its `CellLimit`."""

    control: str
    tp: float
    heading: float
    limit: CellLimit
    linear: tuple[float, str] | None = None
    """The linear loop's limit and criterion (`linear_limit`), where the loop holds
    (an ideal winch), else None."""

    @property
    def linear_agrees(self) -> bool | None:
        """Whether the linear loop's limit lies within `LINEAR_AGREEMENT` of the runs'
        (or within their interval), None without one."""
        if self.linear is None:
            return None
        lim = self.limit
        gap = abs(self.linear[0] - lim.hs_limit)
        half = 0.0 if math.isnan(lim.ci_half_width) else lim.ci_half_width
        return gap <= max(LINEAR_AGREEMENT * lim.hs_limit, half)


def unit_seas(tp: float, heading: float, seeds: int, duration: float, *, preset: str, gamma: float = GAMMA,
              rao=None, step: float | None = None) -> list:
    """The `seeds` realisations (seeds 0 to seeds - 1) of a JONSWAP sea of Hs 1 m, peak
    period `tp` and `heading` at the preset's scale, through `rao` (default the
    preset's hull), tabulated over [0, `duration`] s (`step` s apart: give one step
    to every cell of a chart for one compiled shape). Each scaled by Hs is that
    height's realisation: the common random numbers across heights."""
    rao = rao if rao is not None else _states.hull(preset)
    seas = [_states.Irregular(f"jonswap:Hs=1;Tp={tp:g};heading={heading:g};gamma={gamma:g};seed={s}",
                             Jonswap(1.0, tp, gamma), float(heading), s, HARMONICS, rao) for s in range(seeds)]
    if step is None:
        step = min(_states.knot_step(s) for s in seas)
    return [_states.tabulate(s, duration, step) for s in seas]


def sampling_rate(controls: dict, tps) -> float:
    """Hz, the runs' sampling rate for a chart (`SAMPLES_PER_PERIOD`), whole."""
    fastest = max([BAND[1] / float(min(tps))] + [fastest_mode_hz(p) for p in controls.values()])
    return float(math.ceil(SAMPLES_PER_PERIOD * fastest))


def chart(controls: dict, tps, headings, criteria: Criteria = Criteria(), *, preset: str, seeds: int = SEEDS,
          gamma: float = GAMMA, rao=None, rate: float | None = None, solver: SolverConfig, engine: str, mesh: Mesh | None = None,
          grid: int = HS_GRID, steps: int = BISECTIONS, linear: bool = True, progress=None,
          schedules: dict | None = None) -> list[Cell]:
    """The limiting Hs of every cell of controls x `tps` x `headings` (`cell_limit`).

    `controls` maps a name to its concrete `Params` (the gains, winch and every other
    parameter as the chart is to judge them; their sea is replaced); `rate` (Hz) is
    the runs' sampling rate (default `sampling_rate`), `solver`
    and `engine` as `analysis.batch.evaluate_batch`'s. With `linear`, each cell of a
    control with an ideal winch also gets the linear loop's limit (`linear_limit`,
    `Cell.linear_agrees`), a check. `progress(cell)` is called after each cell.

    `schedules` maps a control's name to its gain schedule (`tuning.schedule.ControlSchedule`):
    an object with `envelope(tp, heading)`, the highest Hs (m) it gives gains for, and
    `gains(hs, tp, heading)`, {gain name: (k,) values, edge units} for heights `hs`
    (k,). Each of that control's runs then takes the gains for its own height, and the
    cell's envelope is the lower of the steepness's and the schedule's (`SCHEDULE`)."""
    schedules = schedules or {}
    scale = _states.FROUDE_SCALE.get(preset, 1.0)
    duration = criteria.transient_s + criteria.exposure_s
    rate = sampling_rate(controls, tps) if rate is None else rate
    n = int(round(duration * rate)) + 1
    ts = jnp.linspace(0.0, duration, n)
    start = int(round(criteria.transient_s * rate))
    # One knot spacing for every cell, the shortest period's: one compiled shape.
    step = _states.knot_step(_states.Irregular("", Jonswap(1.0, float(min(tps))), 0.0))
    loops = {name: spectral.linearise(p) for name, p in controls.items()
             if linear and not p.winch_lag and name not in schedules}
    cells = []
    for tp in tps:
        envelope = float(steepness_limit(tp, scale))
        for heading in headings:
            motions = unit_seas(tp, heading, seeds, duration, preset=preset, gamma=gamma, rao=rao, step=step)
            for name, params in controls.items():
                lv = levels(params, criteria)
                per_seed = jax.tree_util.tree_map(
                    lambda *xs: jnp.stack(xs), *[eqx.tree_at(lambda p: p.sea, params, m) for m in motions])

                sched = schedules.get(name)
                top, cap = envelope, STEEPNESS
                if sched is not None and float(sched.envelope(float(tp), float(heading))) < envelope:
                    top, cap = float(sched.envelope(float(tp), float(heading))), SCHEDULE

                def evaluate(seed_index, hs, per_seed=per_seed, sched=sched, tp=tp, heading=heading):
                    batch = jax.tree_util.tree_map(lambda x: x[np.asarray(seed_index)], per_seed)
                    if sched is not None:  # each run the schedule's gains for its height
                        batch = set_params(batch, {g: jnp.asarray(v, dtype=float) for g, v in sched.gains(
                            np.asarray(hs, dtype=float), float(tp), float(heading)).items()})
                    st, ss = _batch_moments(batch, jnp.asarray(hs, dtype=float), ts, solver, start, engine, mesh)
                    return np.asarray(st), np.asarray(ss)

                limit = cell_limit(evaluate, seeds, top, lv, criteria, grid=grid, steps=steps, envelope_criterion=cap)
                loop = loops.get(name)
                check = None if loop is None else linear_limit(loop, float(tp), float(heading), lv, criteria,
                                                               envelope, preset=preset, gamma=gamma, rao=rao)
                cells.append(Cell(name, float(tp), float(heading), limit, check))
                if progress is not None:
                    progress(cells[-1])
    return cells


# ---- the linear loop's limit, a check -------------------------------------------------------

def linear_limit(loop: spectral.LinearLoop, tp: float, heading: float, lv: Levels, criteria: Criteria,
                 envelope: float, *, preset: str, gamma: float = GAMMA, rao=None,
                 steps: int = 2 * BISECTIONS) -> tuple[float, str]:
    """The limiting Hs (m) and its criterion from the linearised loop's spectral
    moments (`analysis.spectral.moments`, Gaussian) instead of the runs': the same
    criteria (`assess`), scan and bisection. An independent check of a cell where the
    loop holds (the ideal winch; the HMCLM's one-sided pulls are its describing
    function there, docs/operability.md)."""
    rao = rao if rao is not None else _states.hull(preset)
    unit = spectral.moments(loop, _states.Irregular("", Jonswap(1.0, tp, gamma), float(heading), 0, HARMONICS, rao))

    def result(hs):
        return assess(spectral.scaled(loop, unit, float(hs)), lv, criteria)

    heights = scan_heights(envelope)
    fails = [failing(result(h)) for h in heights]
    k = next((j for j, f in enumerate(fails) if f is not None), None)
    if k is None:
        return float(envelope), STEEPNESS
    lo, hi = bisect_limits(lambda x: np.array([failing(result(x[0])) is None]),
                           [heights[k - 1] if k else 0.0], [heights[k]], steps)
    return float(lo[0]), str(failing(result(hi[0])))
