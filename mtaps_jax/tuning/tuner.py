"""Gain tuning: the problem (robust batch, objective, constraints) and its search.

A row of a gain table tunes a few of the gains K, B (MTAPS, Eq. 24) and K_i, K_o
(HMCLM, Eq. 26) for one preset, sea and control, with real winches
(`Taglines.winch_tau`, `winch_rate`), so that one gain set serves both phases of a
lift: positioning (the sea from rest) and the recovery from an initial sway (the
paper's 10 deg). docs/tuning.md states every choice; in short:

- **Members.** A robust batch of `phases x draws` members: seeded phase offsets of
  the sea's components times a Latin hypercube of parameter draws (default +-20 % on
  the masses, L1, the dampings and the joint), each in both scenarios.
- **Objective** (smooth law, per member, then their mean or CVaR): the weighted sum
  of the angles' mean square over the last third against the uncontrolled run's, a
  smooth settling time of the transient to the run from rest, the
  SBP tip's path ellipse (sqrt det of its covariance) against the uncontrolled one,
  and the effort: the lines' tension swing (RMS about its mean, share of the band)
  and the operators' mean pull (share of the safe force).
- **Constraints** on the commanded values, each the smooth maximum (log-sum-exp of
  width `SMOOTH_MAX_WIDTH`, above the true maximum) over members and time: in the
  positioning scenarios no line's command above its band less a headroom, no
  operator's command above the safe force; in both, the hoist cable never slack.
  An augmented Lagrangian carries them.
- **Search.** A Latin-hypercube screen of gain sets on the exact law (one compiled
  call), the best few refined by Adam (optax) on the augmented Lagrangian through
  forward-mode derivatives (`value_and_jacfwd`), the best feasible kept; then
  verified with the exact law on members the optimiser never saw.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._errors import ParameterError, TuneError
from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis.batch import chunked_map, spread
from ..model.grad import value_and_jacfwd
from ..model.params import CLAMP_FLAG, PARAMETERS, Params, check_params, set_param
from ..model.presets import (
    PAPER_INITIAL_SWAY,
    PRESETS,
    initial_sway_deg,
    preset,
    with_control,
    with_payload_mass,
)
from ..model.simulate import SolverConfig, check_status, simulate
from ..sea.motion import ShipMotion
from ..sea.states import FROUDE_SCALE, Irregular, motions, parse_sea

GAIN_NAMES = ("K", "B", "Ki", "Ko")
ROW_KINDS = {
    "mtaps": ("mtaps", ("K", "B")),
    "hmclm-operators": ("hmclm", ("Ki", "Ko")),
    "hmclm": ("hmclm", ("K", "B", "Ki", "Ko")),
}
"""Each kind of row: the control it runs and the gains it tunes. `hmclm-operators`
tunes K_i, K_o on top of its sea's MTAPS row (what the operators add); `hmclm`
tunes all four together."""

SPREAD_NAMES = ("m1", "m2", "L1", "cable_damping", "joint_damping", "joint_stiffness")
"""The parameters the robust batch draws by default (docs/tuning.md, "Members")."""

SMOOTH_MAX_WIDTH = 2e-3
"""Width of the constraints' log-sum-exp (in their normalised units: shares of a band's
width, of the safe force, of the static cable tension). It lies above the true maximum
by at most this times log(samples), and by far less where few samples are near it:
conservative."""
FEASIBLE_TOL = 0.0
"""A constraint's smooth measure at or below this is met (no slack is granted)."""
SCREEN_PENALTY = 100.0
"""Per unit of a constraint's excess, added to the screen's score: any infeasible gain
set ranks below every feasible one of the objective's usual range (0 to about 3)."""


@dataclasses.dataclass(frozen=True)
class Weights:
    """The objective's weights (docs/tuning.md, "Objective")."""

    sway: float = 1.0
    settle: float = 1.0
    area: float = 0.25
    effort: float = 0.25
    angles: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # theta1, psi1, theta2, psi2


@dataclasses.dataclass(frozen=True)
class Limits:
    headroom: float = 0.05  # share of a line's band width kept free below its upper bound
    safe_force: float | None = None  # N; None: the preset's (Table 1, 239 N)
    slack_fraction: float = _metrics.SLACK_FRACTION


@dataclasses.dataclass(frozen=True)
class Search:
    screen: int = 256  # gain sets of the Latin-hypercube screen
    screen_members: int = 4  # robust members each screened set runs (both scenarios)
    span: tuple[float, float] = (0.1, 30.0)  # the screen spans these times the preset's gains
    starts: int = 2  # screened sets refined, at most (kept apart: `next_start`)
    iterations: int = 30  # Adam steps per start
    rounds: int = 3  # augmented-Lagrangian multiplier updates, evenly spread over the iterations
    learning_rate: float = 0.25  # Adam's first step, in log-gain space, decaying to a tenth (cosine)
    penalty: float = 100.0  # the augmented Lagrangian's initial rho (on the objective over its start's value)
    penalty_growth: float = 4.0  # rho's growth at each round while a constraint is violated
    patience: int = 6  # a start stops once its best feasible objective improved < 0.1 % in this many steps; 0: never
    backoff: int = 2  # re-refinements with the constraints tightened by what verification found over them


@dataclasses.dataclass(frozen=True)
class FitDraws:
    """An identification's estimates and covariance (`mtaps identify --out`), from
    which the robust batch draws the parameters the fit freed (`fit_draws`)."""

    source: str  # the result's file, for the table's provenance
    names: tuple[str, ...]
    values: tuple[float, ...]  # edge units, the fit's estimates
    log: tuple[bool, ...]  # internal coordinate log(value), else value / scale
    scale: tuple[float, ...]  # d value / d internal coordinate of a linear one (edge units)
    chol: tuple[tuple[float, ...], ...]  # lower Cholesky factor of the internal covariance

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n draws (n, len(names)), edge units: multivariate normal in the fit's
        internal coordinates (log-normal for positive parameters)."""
        z = rng.standard_normal((n, len(self.names))) @ np.asarray(self.chol).T
        v = np.asarray(self.values)
        return np.where(self.log, v * np.exp(z), v + np.asarray(self.scale) * z)


NOT_OVERRIDDEN = {
    **{g: "a tune chooses the gains; to tune on top of fixed K and B, see the hmclm-operators row" for g in GAIN_NAMES},
    "winch_tau": "give the winch with winch_tau (--winch-tau)", "winch_rate": "give it with winch_rate (--winch-rate)",
    "m2": "give payload masses with masses (--m2): the band scales with them",
    "safe_force": "give it with limits.safe_force (--safe-force)",
}
"""Parameters a tune's `--set` refuses, and where each is given instead."""
FIT_KIND = "mtaps-jax identification"
NOT_DRAWN = ("K", "B", "Ki", "Ko", "winch_tau", "winch_rate")
"""Fitted parameters a tune does not draw: the gains it tunes and the winch it assumes."""


def fit_draws(doc, preset_name: str, source: str) -> FitDraws:
    """The draws of an identification result `doc` (its JSON, `mtaps identify --out`)
    for a tune of `preset_name`: the fit's free model parameters (not its gains, winch,
    biases or initial angles) at their estimates with their covariance. A document
    that is no identification result, lacks a covariance, names another preset or
    leaves a drawn parameter unidentifiable is an error naming what to fix."""
    where = f"--from-fit {source}"
    if not isinstance(doc, dict) or doc.get("kind") != FIT_KIND:
        raise ParameterError(f"{where}: not an identification result (write one with mtaps identify ... --out FIT.json)")
    cov = doc.get("covariance")
    if not isinstance(cov, dict) or not cov.get("names") or not cov.get("internal"):
        raise ParameterError(f"{where}: the result has no covariance; rerun mtaps identify to write one")
    named = doc.get("preset")
    if named is None:
        raise ParameterError(f"{where}: the result names no preset (its records name different presets, or it "
                             "predates schema_version 3); rerun mtaps identify on records of one preset")
    if named != preset_name:
        raise ParameterError(f"{where}: the fit is of the {named} preset, this tune's is {preset_name}; "
                             f"tune --preset {named}, or give a fit of {preset_name}'s records")
    names = list(cov["names"])
    keep = [k for k, nm in enumerate(names) if nm in PARAMETERS and nm not in NOT_DRAWN]
    if not keep:
        raise ParameterError(f"{where}: the fit frees none of the model's parameters a tune draws (it frees "
                             f"{', '.join(names)}); draw with [spread] instead")
    est = doc.get("estimates", {})
    internal = np.array([[np.nan if x is None else x for x in row] for row in cov["internal"]], float)
    edge = np.array([[np.nan if x is None else x for x in row] for row in cov.get("edge", cov["internal"])], float)
    c = internal[np.ix_(keep, keep)]
    kept = [names[k] for k in keep]
    bad = [nm for k, nm in zip(keep, kept) if not np.isfinite(internal[k, keep]).all()]
    if bad:
        raise ParameterError(f"{where}: {', '.join(bad)} unidentifiable in the fit (null covariance); fix "
                             "it in the identification, or refit with records that excite it")
    try:
        chol = np.linalg.cholesky(0.5 * (c + c.T) + 1e-12 * np.diag(np.diag(c)))
    except np.linalg.LinAlgError:
        raise ParameterError(f"{where}: the covariance of {', '.join(kept)} is not positive definite") from None
    values, log, scale = [], [], []
    for k, nm in zip(keep, kept):
        e = est.get(nm) or {}
        v = e.get("value")
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ParameterError(f"{where}: estimates.{nm}.value is missing or not finite")
        values.append(float(v))
        log.append(e.get("transform", "log") == "log")
        scale.append(float(math.sqrt(edge[k, k] / internal[k, k])) if internal[k, k] > 0 else 0.0)
    return FitDraws(source, tuple(kept), tuple(values), tuple(log), tuple(scale),
                    tuple(tuple(map(float, row)) for row in chol))


@dataclasses.dataclass(frozen=True)
class Problem:
    """Everything a tune of one preset needs but its rows (validated on construction)."""

    preset: str = "full-scale"
    duration: float | None = None  # s of each tuning run; None: 60 s full scale, Froude-scaled
    verify_duration: float | None = None  # s of each verification run; None: twice `duration`
    rate: float | None = None  # Hz of the tuning measures' grid; None: 20 Hz full scale, Froude-scaled
    initial_sway_deg: float = PAPER_INITIAL_SWAY["theta2"]  # theta1 = theta2 of the transient scenario
    winch_tau: float | None = None  # s; None: 0.2 s full scale, Froude-scaled
    winch_rate: float | None = None  # N/s; None: the band's width in 2.5 winch_tau
    phases: int = 16
    draws: int = 4
    verify_members: int = 256
    spread: tuple[tuple[str, float], ...] = tuple((n, 0.2) for n in SPREAD_NAMES)
    risk: str = "mean"  # or "cvar:ALPHA"
    seed: int = 0
    fit: FitDraws | None = None  # an identification's estimates and covariance (`fit_draws`); None: [spread] only
    pareto: tuple[float, ...] = ()  # weights of `pareto_term` swept per row (the trade-off); (): none
    pareto_term: str = "effort"  # the objective term whose weight `pareto` sweeps: one of TERMS
    overrides: tuple[tuple[str, float], ...] = ()  # (name, edge-unit value) set on the preset (`--set`, [set])
    weights: Weights = Weights()
    limits: Limits = Limits()
    search: Search = Search()

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ParameterError(f"preset: unknown preset {self.preset!r}; choose from {sorted(PRESETS)}")
        for name in ("duration", "verify_duration", "rate", "winch_tau"):
            v = getattr(self, name)
            if v is not None and not (_real(name, v) and v > 0):
                raise ParameterError(f"{name} = {v} must be finite and > 0")
        if self.winch_rate is not None and not (_real("winch_rate", self.winch_rate) and self.winch_rate >= 0):
            raise ParameterError(f"winch_rate = {self.winch_rate} must be finite and >= 0 (0: unlimited)")
        if not (_real("initial_sway_deg", self.initial_sway_deg) and 0 < self.initial_sway_deg <= 30):
            raise ParameterError(f"initial_sway_deg = {self.initial_sway_deg} must lie in (0, 30] deg")
        for name in ("phases", "draws", "verify_members"):
            if not (_integer(name, getattr(self, name)) and getattr(self, name) >= 1):
                raise ParameterError(f"{name} = {getattr(self, name)!r} must be an integer >= 1")
        _integer("seed", self.seed)
        for name, s in self.spread:
            if name not in PARAMETERS:
                raise ParameterError(f"spread: unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
            if not (_real(f"spread of {name}", s) and 0 < s < 1):
                raise ParameterError(f"spread of {name} = {s} must lie in (0, 1) (a relative half-width; 0.2 is +-20 %)")
        risk_alpha(self.risk)
        if self.fit is not None and not isinstance(self.fit, FitDraws):
            raise ParameterError("fit must be a FitDraws (fit_draws of an identification result)")
        for name, v in self.overrides:
            if name in NOT_OVERRIDDEN:
                raise ParameterError(f"set {name}: {NOT_OVERRIDDEN[name]}")
            if name not in PARAMETERS and name != CLAMP_FLAG:
                raise ParameterError(f"set {name}: unknown parameter; known: {', '.join(PARAMETERS)}, {CLAMP_FLAG}")
            if not _real(f"set {name}", v):
                raise ParameterError(f"set {name} = {v} is not finite")
        if not isinstance(self.pareto, tuple) or not all(_real("pareto", v) and v >= 0 for v in self.pareto):
            raise ParameterError(f"pareto = {self.pareto!r} must be weights >= 0 (e.g. 0.05,0.25,1,4)")
        if self.pareto_term not in TERMS:
            raise ParameterError(f"pareto_term = {self.pareto_term!r}: choose one of {', '.join(TERMS)}")
        w = self.weights
        for name in ("sway", "settle", "area", "effort"):
            v = getattr(w, name)
            if not (_real(f"weights.{name}", v) and v >= 0):
                raise ParameterError(f"weights.{name} = {v} must be finite and >= 0")
        if len(w.angles) != 4 or not all(_real("weights.angles", a) and a >= 0 for a in w.angles) or sum(w.angles) <= 0:
            raise ParameterError(f"weights.angles = {list(w.angles)} must be four finite weights >= 0, not all 0")
        lim = self.limits
        if not (_real("limits.headroom", lim.headroom) and 0 <= lim.headroom < 0.5):
            raise ParameterError(f"limits.headroom = {lim.headroom} must lie in [0, 0.5) (a share of the band's width)")
        if lim.safe_force is not None and not (_real("limits.safe_force", lim.safe_force) and lim.safe_force > 0):
            raise ParameterError(f"limits.safe_force = {lim.safe_force} N must be finite and > 0")
        if not (_real("limits.slack_fraction", lim.slack_fraction) and 0 < lim.slack_fraction < 1):
            raise ParameterError(f"limits.slack_fraction = {lim.slack_fraction} must lie in (0, 1)")
        s = self.search
        lo, hi = s.span
        if not (_real("search.span", lo) and _real("search.span", hi) and 0 < lo < hi):
            raise ParameterError(f"search.span = [{lo}, {hi}] must be an increasing pair of positive factors")
        for name in ("patience", "backoff"):
            if not (_integer(f"search.{name}", getattr(s, name)) and getattr(s, name) >= 0):
                raise ParameterError(f"search.{name} = {getattr(s, name)!r} must be an integer >= 0")
        for name in ("screen", "screen_members", "starts", "iterations", "rounds"):
            if not (_integer(f"search.{name}", getattr(s, name)) and getattr(s, name) >= 1):
                raise ParameterError(f"search.{name} = {getattr(s, name)!r} must be an integer >= 1")
        if s.starts > s.screen:
            raise ParameterError(f"search.starts = {s.starts} exceeds search.screen = {s.screen}")
        if s.screen_members > self.phases * self.draws:
            raise ParameterError(f"search.screen_members = {s.screen_members} exceeds the {self.phases * self.draws} "
                                 "robust members (phases x draws)")
        for name in ("learning_rate", "penalty", "penalty_growth"):
            v = getattr(s, name)
            if not (_real(f"search.{name}", v) and v > 0):
                raise ParameterError(f"search.{name} = {v} must be finite and > 0")

    @property
    def traced(self) -> "Problem":
        """The fields that the compiled measures (`measures`, `exact_metrics`) read: the
        preset (its time scale), the weights, the headroom and slack limits and the
        risk, all else at its default (the safe force reaches them through the
        parameters). The jitted search and verification take this as their static
        argument, so that problems that differ only in their batch sizes, seeds,
        durations (the arrays' shapes carry those), spread, overrides, safe force,
        search or Pareto sweep share their compilations."""
        return Problem(preset=self.preset, weights=self.weights, risk=self.risk,
                       limits=dataclasses.replace(self.limits, safe_force=None))

    # --- the preset's scale (Froude, docs/tuning.md, "Winch") ---
    @property
    def time_scale(self) -> float:
        return 1.0 / math.sqrt(FROUDE_SCALE[self.preset])

    @property
    def run_duration(self) -> float:
        return self.duration or 60.0 * self.time_scale

    @property
    def check_duration(self) -> float:
        return self.verify_duration or 2.0 * self.run_duration

    @property
    def measure_rate(self) -> float:
        return self.rate or 20.0 / self.time_scale

    @property
    def tau(self) -> float:
        return 0.2 * self.time_scale if self.winch_tau is None else self.winch_tau

    def rate_limit(self, params: Params) -> float:
        if self.winch_rate is not None:
            return self.winch_rate
        lo, hi = params.taglines.band
        return float(np.max(np.asarray(hi - lo))) / (2.5 * self.tau) if self.tau > 0 else 0.0


def _real(name: str, v) -> bool:
    """Whether `v` is finite; a value that is no real number (a string, a boolean from a
    configuration file) is an error naming `name`."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParameterError(f"{name} = {v!r} must be a number")
    return math.isfinite(v)


def _integer(name: str, v) -> bool:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ParameterError(f"{name} = {v!r} must be an integer")
    return True


def risk_alpha(risk: str) -> float | None:
    """None for `mean`, alpha for `cvar:alpha` (the mean of the worst 1 - alpha share)."""
    if risk == "mean":
        return None
    if risk.startswith("cvar:"):
        try:
            a = float(risk[5:])
        except ValueError:
            a = float("nan")
        if 0 < a < 1:
            return a
    raise ParameterError(f"risk {risk!r}: give mean or cvar:ALPHA with 0 < ALPHA < 1 (e.g. cvar:0.9)")


# --- the robust batch ---


def latin_hypercube(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """n points in [0, 1)^d, one in each of n equal strata of every axis."""
    u = (rng.permuted(np.tile(np.arange(n), (d, 1)), axis=1).T + rng.uniform(size=(n, d))) / n
    return u


def nominal(problem: Problem, sea: str, control: str, gains: dict | None = None, m2: float | None = None) -> Params:
    """The preset under `sea` and `control` for payload mass `m2` (kg, default the
    preset's; the band scales with it, `with_payload_mass`) with the tuning winch and
    `gains` (edge units; default the preset's), checked."""
    p = preset(problem.preset, sea, control)
    if m2 is not None:
        p = with_payload_mass(p, m2)
    for name, v in problem.overrides:
        p = set_param(p, name, v)
    if problem.limits.safe_force is not None:
        p = set_param(p, "safe_force", problem.limits.safe_force)
    if problem.fit is not None:
        for name, v in zip(problem.fit.names, problem.fit.values):
            p = set_param(p, name, v)
    p = set_param(p, "winch_tau", problem.tau)
    p = set_param(p, "winch_rate", problem.rate_limit(p))
    for g, v in (gains or {}).items():
        p = set_param(p, g, v)
    return check_params(p)


REGULAR_SEA = ("the robust batch offsets a regular sea's phases or draws an irregular sea's seeds, and a recorded "
               "sea has neither; give a regular sea (calm, ss3, ss4, stewart-fig11, stewart-table2 or sine:...) or "
               "an irregular one (ss3-irregular, ss4-irregular, jonswap:... or pm:...)")


def members(base: Params, problem: Problem, n: int, stream: int, sea=None, duration: float | None = None) -> Params:
    """`n` members of the robust batch around `base` as one stacked `Params`: for a
    regular sea, phase offsets of each of its components (uniform); for an irregular
    `sea` (its spec or `sea.states.Irregular`), new seeds of its phases and frequencies,
    each realisation tabulated over [0, `duration`] s on one grid (`sea.states.motions`);
    and a Latin hypercube over the spread (uniform within +-spread, relative).
    `stream` 0 gives the tuning batch (its `phases x draws` grid when `n` is that), 1
    the verification batch: the same seed never gives the verification the
    optimiser's members."""
    spec = parse_sea(sea, problem.preset) if sea is not None else None
    irregular = isinstance(spec, Irregular)
    if not (irregular or isinstance(base.sea, ShipMotion)):
        raise ParameterError(f"tune: {REGULAR_SEA}")
    if irregular and duration is None:
        raise ParameterError("members: an irregular sea's members need the runs' duration")
    rng = np.random.default_rng([problem.seed, stream])
    fit = problem.fit
    drawn = fit.names if fit is not None else ()
    names = [s[0] for s in problem.spread if s[0] not in drawn]
    half = np.array([s[1] for s in problem.spread if s[0] not in drawn])
    grid = stream == 0 and n == problem.phases * problem.draws
    m = problem.draws if grid else n
    k = problem.phases if grid else n
    if irregular:
        phase = rng.integers(0, 2**31 - 1, k)
    else:
        assert isinstance(base.sea, ShipMotion)  # a regular sea: refused above otherwise
        phase = rng.uniform(0, 2 * np.pi, (k,) + base.sea.phase.shape)
    draw = latin_hypercube(rng, m, len(names))
    fitted = fit.draw(rng, m) if fit is not None else np.zeros((m, 0))
    if grid:
        phase = np.repeat(phase, problem.draws, axis=0)
        draw = np.tile(draw, (problem.phases, 1))
        fitted = np.tile(fitted, (problem.phases, 1))
    factor = 1.0 + half * (2.0 * draw - 1.0)
    if irregular:
        assert isinstance(spec, Irregular)
        tables = motions([dataclasses.replace(spec, seed=int(s)) for s in phase], duration)
        seas = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *tables)
        is_sea = lambda x: x is base.sea  # noqa: E731  (not broadcast: replaced by the members' own)
        batch = jax.tree_util.tree_map(lambda x: x if is_sea(x) else jnp.broadcast_to(x, (n,) + jnp.shape(x)),
                                       base, is_leaf=is_sea)
        batch = eqx.tree_at(lambda p: p.sea, batch, seas)
    else:
        assert isinstance(base.sea, ShipMotion)
        batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), base)
        batch = eqx.tree_at(lambda p: p.sea.phase, batch, jnp.asarray(base.sea.phase)[None] + jnp.asarray(phase))
    for k, name in enumerate(names):
        v = np.asarray(PARAMETERS[name].get(base)) * factor[:, k]
        batch = set_param(batch, name, jnp.asarray(v), edge_units=False)
    for k, name in enumerate(drawn):
        batch = set_param(batch, name, jnp.asarray(fitted[:, k]))
    return check_params(batch)


def scenarios(batch: Params, problem: Problem):
    """Each member's two initial states, (n, 2, 8): from rest (positioning, [:, 0])
    and with the initial sway (transient, [:, 1]). A member's two runs share its row
    of the batch, so that sharding the members over devices (`analysis.batch.spread`) gives
    each device both scenarios of its members."""
    n = jnp.shape(batch.bodies.m1)[0]
    a = problem.initial_sway_deg
    sway = initial_sway_deg(theta1=a, theta2=a)
    return jnp.stack([jnp.zeros((n, 8)), jnp.broadcast_to(sway, (n, 8))], axis=1)


def _both(batch: Params, y0, ts, solver: SolverConfig):
    """Each member's two runs (`scenarios`) in one vmap over 2n lanes, a member's two
    side by side (a nested vmap would make the scenarios' axis of 2 the arrays' minor
    one, which XLA's CPU code vectorises over): a `Trajectory` of (n, 2, ...)."""
    n = y0.shape[0]
    twice = jax.tree_util.tree_map(lambda x: jnp.repeat(x, 2, axis=0), batch)
    traj = jax.vmap(lambda p, y: simulate(p, ts, y, solver=solver, throw=False))(twice, y0.reshape(2 * n, -1))
    return jax.tree_util.tree_map(lambda x: x.reshape((n, 2) + x.shape[1:]), traj)


# --- the measures ---


class Reference(eqx.Module):
    """The uncontrolled runs of a batch's members, from rest, over the last third."""

    mean_square: jax.Array  # (n, 4) rad^2
    amplitude_deg: jax.Array  # (n, 4)
    ellipse: jax.Array  # (n,) m^2, sqrt det of the tip's horizontal path covariance
    status: jax.Array  # (n,) int, each run's `Trajectory.status` (`_reference` raises unless OK)


def steady_start(n: int) -> int:
    """Index from which a positioning run's constraints are judged: its last two
    thirds. A sea switched on at t0 with a random phase tilts the crane at once, a
    start-up transient of the simulation, not of the lift (docs/tuning.md)."""
    return _metrics._window(n) // 2


def _ellipse(xy):
    """sqrt det of the covariance of a (m, 2) path: the path ellipse's area over pi."""
    c = xy - xy.mean(0)
    sxx, syy, sxy = (c[:, 0] ** 2).mean(), (c[:, 1] ** 2).mean(), (c[:, 0] * c[:, 1]).mean()
    return jnp.sqrt(jnp.maximum(sxx * syy - sxy * sxy, 0.0) + 1e-30)


def _smax(x):
    return SMOOTH_MAX_WIDTH * jax.nn.logsumexp(jnp.ravel(x) / SMOOTH_MAX_WIDTH)


def reference(batch: Params, ts, solver: SolverConfig) -> Reference:
    """The uncontrolled reference of every member (`Reference`), exact law."""
    def one(p):
        tr = simulate(with_control(p, "none"), ts, jnp.zeros(8, ts.dtype), solver=solver, throw=False)
        w = _metrics._window(ts.shape[0])
        return Reference((tr.q[w:] ** 2).mean(0), _metrics.amplitude_deg(tr.q, tr.qd, tr.t),
                         _ellipse(tr.tip[w:, :2]), tr.status)

    return chunked_map(one, batch, CHUNK)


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


TERMS = ("sway", "settle", "area", "effort")
"""The objective's terms, in `measures`' order of their weights."""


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
    `margin` (3,) is added to the constraints (the back-off of `Tuner.margin`), and
    `terms` (4,), traced, replaces the weights of sway, settle, area and effort
    (`Tuner.terms`, which the Pareto sweep varies without recompiling).

    **Returns:** `(values, parts)`: values = [objective, band, operator, slack] (the
    constraints met at <= 0) and parts, the per-member terms and diagnostics.
    """
    w = problem.weights
    lim = problem.limits
    traj = _both(batch, y0, ts, solver)
    n = y0.shape[0]
    pos = jax.tree_util.tree_map(lambda x: x[:, 0], traj)
    tra = jax.tree_util.tree_map(lambda x: x[:, 1], traj)
    p = batch
    start = _metrics._window(ts.shape[0])
    angles = jnp.asarray(w.angles) / sum(w.angles)
    sway = ((pos.q[:, start:] ** 2).mean(1) / ref.mean_square) @ angles / SWAY_NORM
    settle_s = jax.vmap(lambda a, b: smooth_settling_time(ts, a, b))(tra.q, pos.q)
    settle = settle_s / (SETTLE_NORM_S * problem.time_scale)
    area = jax.vmap(lambda xy: _ellipse(xy))(pos.tip[:, start:, :2]) / ref.ellipse / SWAY_NORM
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
    cmd = pos.tension_cmd[:, steady]
    band = jnp.where(on > 0, (cmd - (hi - lim.headroom * width)[:, None]) / width[:, None], -1.0)
    operator = jnp.where(ops_on > 0, (pos.operator_cmd[:, steady] - safe) / safe, -1.0)
    static = jax.vmap(_metrics.static_cable_tension)(batch)[:, None, None]
    slack = (lim.slack_fraction * static - traj.cable_tension) / static
    clean = lambda e: jnp.where(jnp.isfinite(e), e, DIVERGED_EXCESS)  # noqa: E731
    values = jnp.stack([objective, _smax(clean(band)), _smax(clean(operator)), _smax(clean(slack))])
    if margin is not None:
        values = values.at[1:].add(margin)
    parts = {"cost": cost, "sway": sway, "settle": settle, "settle_s": settle_s, "area": area, "effort": effort,
             "diverged": diverged}
    return values, parts


CONSTRAINTS = ("band", "operator", "slack")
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

    def one(p, y):
        yp, yt = y
        pos = simulate(p, ts, yp, solver=solver, throw=False)
        tra = simulate(p, ts, yt, solver=solver, throw=False)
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
        }

    out = chunked_map(lambda a: one(*a), (batch, y0), CHUNK)
    out["reduction_pct"] = 100.0 * (1.0 - out["amplitude_deg"] / ref.amplitude_deg)
    out["reduction_mean_pct"] = out["reduction_pct"].mean(-1)
    out["area_ratio"] = out["ellipse"] / ref.ellipse
    out["slack_margin"] = out["min_cable_ratio"] - lim.slack_fraction
    return out


def judge(m: dict) -> dict:
    """Which constraints the exact metrics `m` (host arrays, per member) violate, and
    in how many members: {constraint: count}."""
    ok = ~m["diverged"]
    return {
        "diverged": int(np.count_nonzero(m["diverged"])),
        "band": int(np.count_nonzero(ok & (np.min(m["tension_margin_N"], axis=-1) < 0))),
        "operator": int(np.count_nonzero(ok & (np.min(m["operator_margin_N"], axis=-1) < 0))),
        "slack": int(np.count_nonzero(ok & (m["slack_margin"] < 0))),
    }


# --- the search ---


SCREEN_CHUNK = 8
"""Gain sets of the screen vmapped at once (times the screen's runs each)."""


@functools.partial(jit, static_argnames=("names", "problem"))
def _value_and_jacobian(x, batch, y0, ts, solver, ref, margin, terms, names, problem):
    """The smooth law's values (`measures`) and their Jacobian in x, forward mode."""
    smooth = dataclasses.replace(batch, smooth=True)
    loss = lambda x: measures(with_gains(smooth, names, x), y0, ts, solver, ref, problem, margin, terms)  # noqa: E731
    return value_and_jacfwd(loss, x, has_aux=True)


@functools.partial(jit, static_argnames=("names", "problem"))
def _exact_values(xs, batch, y0, ts, solver, ref, margin, terms, names, problem):
    """The exact law's values (`measures`) at each row of xs (m, d)."""
    f = lambda x: measures(with_gains(batch, names, x), y0, ts, solver, ref, problem, margin, terms)[0]  # noqa: E731
    return jax.lax.map(f, xs, batch_size=SCREEN_CHUNK)


_reference_jit = jit(reference)


def _reference(batch: Params, ts, solver: SolverConfig) -> Reference:
    """`reference`, compiled, with a failed uncontrolled run raised on the host
    (`check_status`): the tuner's measures are ratios to these runs."""
    ref = _reference_jit(batch, ts, solver)
    check_status(ref.status, "uncontrolled reference run")
    return ref


_exact_metrics = jit(exact_metrics, static_argnames=("problem",))


class Tuner:
    """One row's problem on its robust batch, and the search's steps on it."""

    def __init__(self, problem: Problem, sea: str, kind: str, fixed: dict, m2: float | None = None):
        if kind not in ROW_KINDS:
            raise ParameterError(f"unknown row kind {kind!r}; choose from {sorted(ROW_KINDS)}")
        self.problem, self.sea, self.kind, self.m2 = problem, sea, kind, m2
        self.control, self.names = ROW_KINDS[kind]
        self.fixed = dict(fixed)
        self.base = nominal(problem, sea, self.control, self.fixed, m2)
        self.preset_gains = {g: float(PARAMETERS[g].get(preset(problem.preset))) for g in GAIN_NAMES}
        d = problem.run_duration
        self.ts = jnp.linspace(0.0, d, int(round(d * problem.measure_rate)) + 1)
        self.solver = SolverConfig(rtol=TUNE_RTOL, atol=TUNE_ATOL, stop_deg=STOP_DEG)
        self.fwd = SolverConfig(rtol=TUNE_RTOL, atol=TUNE_ATOL, adjoint="forward", stop_deg=STOP_DEG)
        n = problem.phases * problem.draws
        self.batch = spread(members(self.base, problem, n, 0, sea, problem.run_duration))
        self.ref = _reference(self.batch, self.ts, SolverConfig(rtol=TUNE_RTOL, atol=TUNE_ATOL))
        self.y0 = spread(scenarios(self.batch, problem))
        s = problem.search.screen_members
        first = lambda tree: spread(jax.tree_util.tree_map(lambda x: x[:s], tree))  # noqa: E731
        self.screen_batch, self.screen_y0, self.screen_ref = first(self.batch), first(self.y0), first(self.ref)
        self.terms = np.asarray(term_weights(problem.weights), float)
        """The objective's weights of sway, settle, area and effort (traced: the Pareto
        sweep sets the effort's without recompiling)."""
        self.margin = np.zeros(len(CONSTRAINTS))
        """Added to each constraint's measure (normalised units) in the refinement and
        the robust values: 0, raised by `backoff` where verification found members
        over a constraint the robust batch met."""

    def x_of(self, gains: dict) -> np.ndarray:
        return np.log(np.array([gains[g] / self.preset_gains[g] for g in self.names]))

    def gains_of(self, x) -> dict:
        return {**self.fixed, **{g: float(self.preset_gains[g] * math.exp(float(v))) for g, v in zip(self.names, x)}}

    def screen(self, extra_starts=()):
        """The Latin-hypercube screen on the exact law over the first
        `screen_members` members, with the preset's gains and `extra_starts` (x
        vectors) first: (xs (m, d), values (m, 4), scores (m,))."""
        p = self.problem
        lo, hi = (math.log(v) for v in p.search.span)
        rng = np.random.default_rng([p.seed, 2, len(self.names)])
        xs = lo + (hi - lo) * latin_hypercube(rng, p.search.screen, len(self.names))
        xs = np.concatenate([np.zeros((1, len(self.names))), *[np.asarray(e)[None] for e in extra_starts], xs])
        values = np.asarray(_exact_values(jnp.asarray(xs), self.screen_batch, self.screen_y0, self.ts, self.solver,
                                          self.screen_ref, jnp.asarray(self.margin), jnp.asarray(self.terms), self.names,
                                          p.traced))
        return xs, values, score(values)

    def robust(self, xs):
        """The exact law's values on the whole robust batch at each row of xs, padded
        to a multiple of `SCREEN_CHUNK` rows (the batch `_exact_values` maps over): the
        search's candidate lists of 1 to 8 rows share one compiled call, 9 to 16
        another, and a list shorter than 8 costs as much as 8."""
        xs = np.atleast_2d(np.asarray(xs, float))
        m = xs.shape[0]
        padded = np.concatenate([xs, np.repeat(xs[-1:], -m % SCREEN_CHUNK, axis=0)])
        return np.asarray(_exact_values(jnp.asarray(padded), self.batch, self.y0, self.ts, self.solver, self.ref,
                                        jnp.asarray(self.margin), jnp.asarray(self.terms), self.names,
                                        self.problem.traced))[:m]

    def value_and_jacobian(self, x):
        (values, parts), jac = _value_and_jacobian(jnp.asarray(x), self.batch, self.y0, self.ts, self.fwd, self.ref,
                                                   jnp.asarray(self.margin), jnp.asarray(self.terms), self.names,
                                                   self.problem.traced)
        return np.asarray(values), jax.tree_util.tree_map(np.asarray, parts), np.asarray(jac)

    def optimizer(self, iterations: int):
        """Adam (optax), in log-gain space, its step decaying from the search's learning
        rate to `LR_FLOOR` of it over `iterations` (cosine): large steps cross the
        log-gain span, small ones settle on an active constraint."""
        lr = self.problem.search.learning_rate
        return optax.adam(optax.cosine_decay_schedule(lr, max(1, iterations), alpha=LR_FLOOR))

    def resume(self, doc: dict) -> "RefineState":
        """A refinement state saved by `RefineState.to_json`."""
        return RefineState.from_json(doc, self.optimizer(1).init(jnp.zeros(len(self.names))))

    def backoff(self, m: dict, values=None) -> bool:
        """Tighten each constraint that the exact verification metrics `m`
        (`exact_metrics`, host arrays) found over, by 1.5 times its worst excess e (in
        the measures' normalised units) plus one smooth-maximum width w: `margin` rises
        to the larger of margin + 1.5 e + w and, when the verified gains' robust
        values `values` (4,) are given, 1.5 (e - g) + w with g their constraint's
        robust measure less the margin, so that the verified gains themselves fail
        the tightened batch however far inside it they were; True when any was over."""
        ok = ~np.asarray(m["diverged"])
        width = float(np.max(np.asarray(self.base.taglines.band[1] - self.base.taglines.band[0])))
        safe = float(self.base.operators.safe_force)
        excess = np.array([
            -np.min(m["tension_margin_N"][ok], initial=np.inf) / width,
            -np.min(m["operator_margin_N"][ok], initial=np.inf) / safe,
            -np.min(m["slack_margin"][ok], initial=np.inf),
        ])
        over = np.isfinite(excess) & (excess > 0)
        tightened = self.margin + 1.5 * excess + SMOOTH_MAX_WIDTH
        if values is not None:
            g = np.asarray(values, float)[1:] - self.margin
            tightened = np.maximum(tightened, np.where(np.isfinite(g), 1.5 * (excess - g) + SMOOTH_MAX_WIDTH, 0.0))
        self.margin = np.where(over, tightened, self.margin)
        return bool(np.any(over))

    def refine(self, x0, state=None, on_step=None, iterations=None, explored=()):
        """Adam (optax) on the augmented Lagrangian from `x0`, or from a saved `state`
        (`RefineState`, resumed where it stopped), for `iterations` (default the
        search's), until `search.patience` steps improve its best feasible objective
        by less than `PATIENCE_RTOL`, or until its iterate joins one of the
        `explored` paths (earlier starts' `path`s on the same problem, `joins`);
        returns the final state, with its history and its best iterate feasible on
        the smooth measures."""
        s = self.problem.search
        iterations = s.iterations if iterations is None else iterations
        opt = self.optimizer(iterations)
        if state is None:
            x0 = np.asarray(x0, float)
            state = RefineState(x=x0, opt=opt.init(jnp.asarray(x0)), lam=np.zeros(len(CONSTRAINTS)),
                                rho=float(s.penalty), it=0, history=[], best=None, scale=None)
        every = max(1, iterations // s.rounds)
        while (state.it < iterations and not stalled(state.history, s.patience)
               and not joined(state, explored)):
            values, parts, jac = self.value_and_jacobian(state.x)
            if not (np.all(np.isfinite(values)) and np.all(np.isfinite(jac))):
                raise TuneError(
                    f"tune: a non-finite objective or gradient at gains {self.gains_of(state.x)}; the solve "
                    "diverged (narrow search.span, or check the winch and the preset)")
            if state.scale is None:
                state.scale = objective_scale(values[0], parts)
            lam, rho = state.lam, state.rho
            mult = np.maximum(0.0, lam + rho * values[1:])
            grad = jac[0] / state.scale + mult @ jac[1:]
            feasible = bool(np.all(values[1:] <= FEASIBLE_TOL))
            state.history.append({
                "iteration": state.it, "x": state.x.tolist(), "objective": float(values[0]),
                "violation": float(np.maximum(values[1:], 0).max()),
                "lagrangian": float(values[0] / state.scale + ((mult**2 - lam**2) / (2 * rho)).sum()),
                "constraints": values[1:].tolist(), "feasible": feasible,
            })
            if feasible and (state.best is None or values[0] < state.best["objective"]):
                state.best = {"x": state.x.tolist(), "objective": float(values[0]), "iteration": state.it}
            updates, state.opt = opt.update(jnp.asarray(grad), state.opt, jnp.asarray(state.x))
            state.x = np.asarray(optax.apply_updates(jnp.asarray(state.x), updates))
            state.it += 1
            if state.it % every == 0:
                state.lam = mult
                if np.any(values[1:] > FEASIBLE_TOL):
                    state.rho = rho * s.penalty_growth
            if on_step is not None:
                on_step(state)
        return state


def objective_scale(objective, parts) -> float:
    """The augmented Lagrangian's unit of the objective (`RefineState.scale`): the
    members' mean cost over those that did not diverge (a diverged member's
    `DIVERGED_COST` would inflate it a hundredfold), at least 1."""
    kept = np.asarray(parts["cost"])[~np.asarray(parts["diverged"])]
    return max(float(np.mean(kept)) if kept.size else abs(float(objective)), 1.0)


LR_FLOOR = 0.1
"""The learning rate's last value, as a share of its first (`Tuner.optimizer`)."""
PATIENCE_RTOL = 1e-3
"""A start's best feasible objective must improve by this share within
`search.patience` steps, or the start stops: Adam's last steps then only wander."""


def stalled(history: list, patience: int) -> bool:
    """Whether the last `patience` steps of `history` were feasible at times and none
    of them improved its best feasible objective by `PATIENCE_RTOL` (never with no
    feasible step before them, nor while the recent steps are all infeasible: a
    refinement on an active constraint approaches it from outside)."""
    if patience <= 0 or len(history) <= patience:
        return False
    before = [h["objective"] for h in history[:-patience] if h["feasible"]]
    recent = [h["objective"] for h in history[-patience:] if h["feasible"]]
    if not before or not recent:
        return False
    best = min(before)
    return min(recent) > best - PATIENCE_RTOL * abs(best)


START_SEPARATION = math.log(2.0)
"""Least distance (Euclidean, log-gain) from a screened set to every earlier start's
path for it to start a refinement (`next_start`): a factor 2 in one gain. The
screen's two best sets often sit side by side in one basin (the committed
full-scale ss3 MTAPS row's two starts began 0.12 apart and ended 0.01 apart after 30
steps each), and a second start there spends its steps finding the first's optimum
again. The multi-level single-linkage rule of global optimisation (Rinnooy Kan and
Timmer, 1987, Mathematical Programming 39) in its simplest form: start a local
search only far from those already run."""
MERGE_RADIUS = 0.1
"""A start stops once an iterate comes within this log-gain distance (10 % in the
gains) of an earlier start's path (`joins`, each new iterate against the path's
segments): from there Adam would retrace what that start found. Under the first
steps' length (0.25 in each gain) and four times the last ones' (0.025): an early
step may jump across a path unseen, and a start running beside one within 0.1
merges."""


def path(state) -> np.ndarray:
    """A refinement's path in log-gain space: its iterates in order, the last one
    (not yet evaluated) included, (n, d)."""
    return np.asarray([h["x"] for h in state.history] + [np.asarray(state.x).tolist()], float)


def distance_to_path(x, points) -> float:
    """Euclidean distance from x (d,) to the polyline through `points` (n, d)."""
    x, points = np.asarray(x, float), np.atleast_2d(np.asarray(points, float))
    if len(points) == 1:
        return float(np.linalg.norm(x - points[0]))
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.clip(np.einsum("nd,nd->n", x - a, ab) / np.maximum(np.einsum("nd,nd->n", ab, ab), 1e-300), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - x, axis=1)))


def joins(x, explored, radius: float = MERGE_RADIUS) -> bool:
    """Whether x lies within `radius` of any of the `explored` paths."""
    return any(distance_to_path(x, p) < radius for p in explored)


def joined(state, explored) -> bool:
    """Whether a refinement (`RefineState`) that has taken a step stands on one of the
    `explored` paths: where `Tuner.refine` stops it."""
    return bool(state.history) and joins(state.x, explored)


def next_start(xs, order, explored, forced=()) -> int | None:
    """The next start of a row's refinement: the first of `forced` (screen indices)
    not yet started, else the best-ranked screened set (`order`) at least
    `START_SEPARATION` from every `explored` path (`path`); None when none is."""
    if len(explored) < len(forced):
        return int(forced[len(explored)])
    for i in order:
        if not joins(xs[i], explored, START_SEPARATION):
            return int(i)
    return None


TUNE_RTOL = 1e-6
TUNE_ATOL = 1e-8
"""The tuning solves' tolerances: as `simulate`'s defaults, so that the exact law's
values on the robust batch are those a user's runs would give."""


def score(values) -> np.ndarray:
    """The screen's ranking: the objective plus `SCREEN_PENALTY` per unit of excess;
    a non-finite value ranks last."""
    s = values[:, 0] + SCREEN_PENALTY * np.maximum(values[:, 1:], 0.0).sum(1)
    return np.where(np.isfinite(s), s, np.inf)


@dataclasses.dataclass
class RefineState:
    x: np.ndarray
    opt: object
    lam: np.ndarray
    rho: float
    it: int
    history: list
    best: dict | None
    scale: float | None = None
    """The objective's unit in the augmented Lagrangian: its value at the start (at
    least 1), so that the penalty rho weighs a constraint's excess against the
    objective's relative change wherever the targets are out of reach (an ss4
    objective of 25 against ss3's 2 at the same rho left the band's penalty 10 times
    weaker there, and the iterates oscillated about it)."""

    def to_json(self) -> dict:
        leaves = [np.asarray(v).tolist() for v in jax.tree_util.tree_leaves(self.opt)]
        return {"x": self.x.tolist(), "opt": leaves, "lam": self.lam.tolist(), "rho": self.rho, "it": self.it,
                "history": self.history, "best": self.best, "scale": self.scale}

    @classmethod
    def from_json(cls, doc: dict, template) -> "RefineState":
        treedef = jax.tree_util.tree_structure(template)
        like = jax.tree_util.tree_leaves(template)
        leaves = [jnp.asarray(v, dtype=jnp.asarray(t).dtype) for v, t in zip(doc["opt"], like)]
        return cls(np.asarray(doc["x"], float), jax.tree_util.tree_unflatten(treedef, leaves),
                   np.asarray(doc["lam"], float), float(doc["rho"]), int(doc["it"]), list(doc["history"]), doc["best"],
                   doc["scale"])


def verify(problem: Problem, sea: str, control: str, gains: dict, m2: float | None = None, *, real: bool = True,
           ideal: bool = True):
    """The exact law on `problem.verify_members` members the optimiser never saw
    (stream 1), over `problem.check_duration` on the metrics' grid: per-member metrics
    (`exact_metrics`) with the tuning winch (`real`) and beside them with the ideal
    winch (`ideal`), both against one uncontrolled reference (which has no winch to
    lag, nor gains: `verification_reference`).

    The members stay on one device, unlike the search's (`Tuner`): a verification's
    runs save 12,000 and more samples each, large enough for XLA to split its kernels
    over the CPU's cores on one device, and sharded over one device per core it took
    39 to 44 s against 22 to 28 s (fresh processes alternated three times, 2026-12-21,
    the full-scale ss3 MTAPS row; docs/performance.md, "Batches across the CPU's
    cores").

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
        out.append(jax.tree_util.tree_map(np.asarray, _exact_metrics(batch, y0, ts, solver, ref, problem=problem.traced)))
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
    return _reference(batch, ts, SolverConfig())  # on one device, as `verify`
