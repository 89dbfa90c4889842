"""Gain tuning's problem: what a row tunes (`ROW_KINDS`), its objective's weights,
its limits and search settings (`Weights`, `Limits`, `Search`), the parameters'
draws (`FitDraws`, from an identification's covariance), the whole problem
(`Problem`), and its robust batch: the members (seeded sea phases times a Latin
hypercube of parameter draws) and their two scenarios (positioning from rest, the
recovery from the paper's 10 deg sway). docs/tuning.md, "Members"."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from ..analysis import metrics as _metrics
from ..analysis.engine import ENGINES
from ..model.params import CLAMP_FLAG, PARAMETERS, Params, check_params, set_param, set_params
from ..model.presets import (
    PAPER_INITIAL_SWAY,
    PRESETS,
    initial_sway_deg,
    preset,
    with_payload_mass,
)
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
    exceedance_probability: float | None = None  # irregular seas: each constraint's largest probability of at
    # least one exceedance during `exposure_s` (docs/tuning.md, "Statistical constraints"); None: no member over
    exposure_s: float = 1800.0  # s, the lift's exposure the probability is taken over (30 min)


STEP_RULES = ("adam", "trust-region")
"""The refinement's step rules (`Search.step_rule`; `search.Tuner.optimizer`)."""


@dataclasses.dataclass(frozen=True)
class Search:
    screen: int = 256  # gain sets of the Latin-hypercube screen
    screen_members: int = 4  # robust members each screened set runs (both scenarios)
    span: tuple[float, float] = (0.1, 30.0)  # the screen spans these times the preset's gains
    starts: int = 2  # screened sets refined, at most (kept apart: `next_start`)
    iterations: int = 30  # steps per start (each a solve of the robust batch with its derivatives)
    rounds: int = 3  # augmented-Lagrangian multiplier updates, evenly spread over the iterations
    learning_rate: float = 0.25  # Adam's first step, in log-gain space, decaying to a tenth (cosine); the
    # trust region's first radius is this times sqrt(gains)
    penalty: float = 100.0  # the augmented Lagrangian's initial rho (on the objective over its start's value)
    penalty_growth: float = 4.0  # rho's growth at each round while a constraint is violated
    patience: int = 6  # a start stops once its best feasible objective improved < 0.1 % in this many steps; 0: never
    backoff: int = 2  # re-refinements with the constraints tightened by what verification found over them
    step_rule: str = "adam"  # the refinement's steps: "adam" (optax), or "trust-region" (quasi-Newton on the
    # augmented Lagrangian, tuning.trust; docs/tuning.md, "Search")
    engine: str | None = None  # the batch engine of the tune's solves (analysis.engine): map (independent
    # solves), vmap, or None for the backend's (map on the CPU, vmap on an accelerator; docs/tuning.md, "The batch engine")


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
    names = cov["names"]
    if not (isinstance(names, list) and all(isinstance(nm, str) for nm in names)):
        raise ParameterError(f"{where}: covariance.names must be a list of parameter names")
    n = len(names)
    for key in ("internal", "edge"):
        m = cov.get(key, cov["internal"])
        if not (isinstance(m, list) and len(m) == n and all(isinstance(row, list) and len(row) == n for row in m)
                and all(x is None or (isinstance(x, (int, float)) and not isinstance(x, bool)) for row in m
                        for x in row)):
            raise ParameterError(f"{where}: covariance.{key} must be a {n} x {n} list of numbers (or null), one row "
                                 "and column per name; rerun mtaps identify to write a whole result")
    est = doc.get("estimates", {})
    if not (isinstance(est, dict) and all(isinstance(e, dict) for e in est.values())):
        raise ParameterError(f"{where}: estimates must be an object of {{name: {{value, ...}}}}; rerun mtaps identify "
                             "to write a whole result")
    names = list(names)
    keep = [k for k, nm in enumerate(names) if nm in PARAMETERS and nm not in NOT_DRAWN]
    if not keep:
        raise ParameterError(f"{where}: the fit frees none of the model's parameters a tune draws (it frees "
                             f"{', '.join(names)}); draw with [spread] instead")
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
        if not (_integer("seed", self.seed) and self.seed >= 0):
            raise ParameterError(f"seed = {self.seed} must be an integer >= 0 (NumPy's seeds are)")
        if self.check_duration < self.run_duration:
            raise ParameterError(f"verify_duration = {self.check_duration:g} s is shorter than the tuning runs' "
                                 f"duration = {self.run_duration:g} s: a verification judges the gains over at least "
                                 "as long a run as the search saw (default: twice as long)")
        if self.search.step_rule not in STEP_RULES:
            raise ParameterError(f"search.step_rule = {self.search.step_rule!r}; choose from {', '.join(STEP_RULES)}")
        if self.search.engine is not None and self.search.engine not in ENGINES:
            raise ParameterError(f"search.engine = {self.search.engine!r}; choose from {', '.join(ENGINES)}, or leave "
                                 "it out for the backend's default")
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
        if w.sway + w.settle + w.area + w.effort <= 0:
            raise ParameterError("weights: sway, settle, area and effort are all 0, so the objective is 0 for any "
                                 "gains; give at least one a positive weight")
        if len(w.angles) != 4 or not all(_real("weights.angles", a) and a >= 0 for a in w.angles) or sum(w.angles) <= 0:
            raise ParameterError(f"weights.angles = {list(w.angles)} must be four finite weights >= 0, not all 0")
        lim = self.limits
        if not (_real("limits.headroom", lim.headroom) and 0 <= lim.headroom < 0.5):
            raise ParameterError(f"limits.headroom = {lim.headroom} must lie in [0, 0.5) (a share of the band's width)")
        if lim.safe_force is not None and not (_real("limits.safe_force", lim.safe_force) and lim.safe_force > 0):
            raise ParameterError(f"limits.safe_force = {lim.safe_force} N must be finite and > 0")
        if not (_real("limits.slack_fraction", lim.slack_fraction) and 0 < lim.slack_fraction < 1):
            raise ParameterError(f"limits.slack_fraction = {lim.slack_fraction} must lie in (0, 1)")
        p = lim.exceedance_probability
        if p is not None and not (_real("limits.exceedance_probability", p) and 1e-9 <= p <= 0.5):
            raise ParameterError(f"limits.exceedance_probability = {p} must lie in [1e-9, 0.5] (0.01: 1 % over the "
                                 "exposure), or be left out for the deterministic constraint")
        if not (_real("limits.exposure_s", lim.exposure_s) and 1.0 <= lim.exposure_s <= 86400.0):
            raise ParameterError(f"limits.exposure_s = {lim.exposure_s} s must lie in [1, 86400] (a lift's exposure)")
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
        preset (its time scale), the weights, the headroom and slack limits, the
        risk and the batch engine, all else at its default (the safe force reaches
        them through the parameters). The jitted search and verification take this
        as their static argument, so that problems that differ only in their batch
        sizes, seeds, durations (the arrays' shapes carry those), spread, overrides,
        safe force, the rest of the search or Pareto sweep share their compilations."""
        return Problem(preset=self.preset, weights=self.weights, risk=self.risk,
                       limits=dataclasses.replace(self.limits, safe_force=None),
                       search=Search(engine=self.search.engine))

    def statistical(self, sea) -> bool:
        """Whether a row in `sea` takes the statistical constraints: an irregular sea
        under a configuration that gives `limits.exceedance_probability`. Regular
        seas keep the deterministic ones (no member over)."""
        return self.limits.exceedance_probability is not None and isinstance(parse_sea(sea, self.preset), Irregular)

    def traced_for(self, sea) -> "Problem":
        """`traced` for a row in `sea`: its statistical limits dropped where the row
        keeps the deterministic constraints (`statistical`)."""
        t = self.traced
        if self.statistical(sea):
            return t
        return dataclasses.replace(t, limits=dataclasses.replace(t.limits, exceedance_probability=None))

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
    p = set_params(p, problem.overrides)
    if problem.limits.safe_force is not None:
        p = set_param(p, "safe_force", problem.limits.safe_force)
    if problem.fit is not None:
        p = set_params(p, zip(problem.fit.names, problem.fit.values))
    p = set_param(p, "winch_tau", problem.tau)
    p = set_param(p, "winch_rate", problem.rate_limit(p))
    return check_params(set_params(p, gains or {}))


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


TERMS = ("sway", "settle", "area", "effort")
"""The objective's terms, in `measures`' order of their weights."""
