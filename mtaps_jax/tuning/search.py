"""Gain tuning's search: a Latin-hypercube screen of gain sets on the exact law, the
best few refined by Adam (optax) on the augmented Lagrangian through forward-mode
derivatives, the best feasible kept, and the back-off after a verification over a
constraint (`Tuner`); the refinement's state (`RefineState`) and its stopping and
merging rules. docs/tuning.md, "Search"."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._errors import ParameterError, TuneError
from ..analysis.batch import spread
from ..model.params import PARAMETERS
from ..model.presets import (
    preset,
)
from ..model.simulate import SolverConfig
from .measures import (
    CONSTRAINTS,
    SCREEN_CHUNK,
    SMOOTH_MAX_WIDTH,
    STOP_DEG,
    _exact_values,
    _reference,
    _value_and_jacobian,
    term_weights,
)
from .problem import GAIN_NAMES, ROW_KINDS, Problem, latin_hypercube, members, nominal, scenarios

FEASIBLE_TOL = 0.0
"""A constraint's smooth measure at or below this is met (no slack is granted)."""
SCREEN_PENALTY = 100.0
"""Per unit of a constraint's excess, added to the screen's score: any infeasible gain
set ranks below every feasible one of the objective's usual range (0 to about 3)."""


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
