"""Gain tuning's search: a Latin-hypercube screen of gain sets on the exact law, the
best few refined by Adam (optax) on the augmented Lagrangian through derivatives from
the forward sensitivity equations under their own error control, the best feasible kept, and the back-off after a verification over a
constraint (`Tuner`); the refinement in optax's form (`Refinement`: `init` and `step`,
pure, on an immutable `RefineState`, which is also its checkpoint) and its stopping
and merging rules. docs/tuning.md, "Search"."""

from __future__ import annotations

import dataclasses
import math
import typing

import equinox as eqx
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
    TANGENT_RTOL,
    _exact_values,
    _reference,
    _value_and_jacobian,
    term_weights,
)
from .problem import GAIN_NAMES, ROW_KINDS, Problem, latin_hypercube, members, nominal, scenarios
from .trust import TrustRegion, TrustState, lagrangian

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
        self.traced = problem.traced_for(sea)
        """The compiled measures' static problem: the row's constraints, statistical in
        an irregular sea where the configuration asks (`Problem.statistical`)."""
        self.fixed = dict(fixed)
        self.base = nominal(problem, sea, self.control, self.fixed, m2)
        self.preset_gains = {g: float(PARAMETERS[g].get(preset(problem.preset))) for g in GAIN_NAMES}
        d = problem.run_duration
        self.ts = jnp.linspace(0.0, d, int(round(d * problem.measure_rate)) + 1)
        self.solver = SolverConfig(rtol=TUNE_RTOL, atol=TUNE_ATOL, stop_deg=STOP_DEG)
        self.fwd = self.solver
        """The refinement's solves (`value_and_jacobian`), their derivatives' error held to
        `tangent_rtol` beside them."""
        self.tangent_rtol = TANGENT_RTOL
        n = problem.phases * problem.draws
        self.batch = spread(members(self.base, problem, n, 0, sea, problem.run_duration))
        self.ref = _reference(self.batch, self.ts, SolverConfig(rtol=TUNE_RTOL, atol=TUNE_ATOL), problem.search.engine)
        self.y0 = spread(scenarios(self.batch, problem))
        s = problem.search.screen_members
        first = lambda tree: spread(jax.tree_util.tree_map(lambda x: x[:s], tree))  # noqa: E731
        self.screen_batch, self.screen_y0, self.screen_ref = first(self.batch), first(self.y0), first(self.ref)
        self.terms = np.asarray(term_weights(problem.weights), float)
        """The objective's weights of sway, settle, area and effort (traced: the Pareto
        sweep sets the effort's without recompiling)."""

    def x_of(self, gains: dict) -> np.ndarray:
        return np.log(np.array([gains[g] / self.preset_gains[g] for g in self.names]))

    def gains_of(self, x) -> dict:
        return {**self.fixed, **{g: float(self.preset_gains[g] * math.exp(float(v))) for g, v in zip(self.names, x)}}

    def screen(self, extra_starts=(), margin=None):
        """The Latin-hypercube screen on the exact law over the first
        `screen_members` members, with the preset's gains and `extra_starts` (x
        vectors) first, the constraints with `margin` added (`no_margin` if None):
        (xs (m, d), values (m, 4), scores (m,))."""
        p = self.problem
        lo, hi = (math.log(v) for v in p.search.span)
        rng = np.random.default_rng([p.seed, 2, len(self.names)])
        xs = lo + (hi - lo) * latin_hypercube(rng, p.search.screen, len(self.names))
        xs = np.concatenate([np.zeros((1, len(self.names))), *[np.asarray(e)[None] for e in extra_starts], xs])
        values = np.asarray(_exact_values(jnp.asarray(xs), self.screen_batch, self.screen_y0, self.ts, self.solver,
                                          self.screen_ref, jnp.asarray(_margin(margin)), jnp.asarray(self.terms),
                                          self.names, self.traced))
        return xs, values, score(values)

    def robust(self, xs, margin=None):
        """The exact law's values on the whole robust batch at each row of xs, the
        constraints with `margin` (3,) added (`no_margin` if None), padded to a
        multiple of `SCREEN_CHUNK` rows (the batch `_exact_values` maps over): the
        search's candidate lists of 1 to 8 rows share one compiled call, 9 to 16
        another, and a list shorter than 8 costs as much as 8."""
        xs = np.atleast_2d(np.asarray(xs, float))
        m = xs.shape[0]
        padded = np.concatenate([xs, np.repeat(xs[-1:], -m % SCREEN_CHUNK, axis=0)])
        return np.asarray(_exact_values(jnp.asarray(padded), self.batch, self.y0, self.ts, self.solver, self.ref,
                                        jnp.asarray(_margin(margin)), jnp.asarray(self.terms), self.names,
                                        self.traced))[:m]

    def value_and_jacobian(self, x, margin=None):
        """The smooth measures on the robust batch at x (d,), the constraints with
        `margin` (3,) added (`no_margin` if None), and their Jacobian (the runs'
        derivatives from the sensitivity equations, held to `tangent_rtol`):
        (values (4,), parts (the members' `cost` and `diverged`), jacobian (4, d)),
        host arrays, the arguments of `Refinement.step`. The refinement's solve."""
        (values, parts), jac = _value_and_jacobian(jnp.asarray(x), self.batch, self.y0, self.ts, self.fwd,
                                                   jnp.asarray(self.tangent_rtol), self.ref,
                                                   jnp.asarray(_margin(margin)), jnp.asarray(self.terms), self.names,
                                                   self.traced)
        return np.asarray(values), jax.tree_util.tree_map(np.asarray, parts), np.asarray(jac)

    def optimizer(self, iterations: int):
        """The refinement's step rule (`search.step_rule`): Adam (optax), in log-gain
        space, its step decaying from the search's learning rate to `LR_FLOOR` of it
        over `iterations` (cosine: large steps cross the log-gain span, small ones
        settle on an active constraint); or the quasi-Newton `TrustRegion`, its first
        radius the length of Adam's first step."""
        lr = self.problem.search.learning_rate
        if self.problem.search.step_rule == "trust-region":
            return TrustRegion(radius=lr * math.sqrt(len(self.names)))
        return optax.adam(optax.cosine_decay_schedule(lr, max(1, iterations), alpha=LR_FLOOR))

    def refinement(self, iterations: int | None = None, explored=()) -> "Refinement":
        """The search's refinement (`Refinement`) for `iterations` steps (default the
        search's), stopping where it joins one of the `explored` paths."""
        s = self.problem.search
        iterations = s.iterations if iterations is None else iterations
        return Refinement(self.optimizer(iterations), iterations, max(1, iterations // s.rounds), float(s.penalty),
                          s.penalty_growth, s.patience, tuple(explored))

    def resume(self, doc: dict) -> "RefineState":
        """A refinement state saved by `RefineState.to_json`."""
        return RefineState.from_json(doc, self.optimizer(1))

    def backoff(self, margin, m: dict, values=None) -> tuple[np.ndarray, bool]:
        """The constraints' margins (3,) after the exact verification metrics `m`
        (`exact_metrics`, host arrays), from `margin`: each constraint found over is
        tightened by 1.5 times its worst excess e (in the measures' normalised
        units) plus one smooth-maximum width w, its margin rising to the larger of
        margin + 1.5 e + w and, when the verified gains' robust values `values` (4,)
        are given, 1.5 (e - g) + w with g their constraint's robust measure less the
        margin, so that the verified gains themselves fail the tightened batch
        however far inside it they were. Returns (the new margins, whether any was
        over); `margin` is left as it was."""
        margin = np.asarray(margin, float)
        ok = ~np.asarray(m["diverged"])
        width = float(np.max(np.asarray(self.base.taglines.band[1] - self.base.taglines.band[0])))
        safe = float(self.base.operators.safe_force)
        excess = np.array([
            -np.min(m["tension_margin_N"][ok], initial=np.inf) / width,
            -np.min(m["operator_margin_N"][ok], initial=np.inf) / safe,
            -np.min(m["slack_margin"][ok], initial=np.inf),
        ])
        if "statistics" in m:  # the statistical constraints' own excess, in the same units
            excess = np.array([m["statistics"]["excess"][c] for c in CONSTRAINTS])
        over = np.isfinite(excess) & (excess > 0)
        tightened = margin + 1.5 * excess + SMOOTH_MAX_WIDTH
        if values is not None:
            g = np.asarray(values, float)[1:] - margin
            tightened = np.maximum(tightened, np.where(np.isfinite(g), 1.5 * (excess - g) + SMOOTH_MAX_WIDTH, 0.0))
        return np.where(over, tightened, margin), bool(np.any(over))

    def refine(self, x0, state=None, on_step=None, iterations=None, explored=(), margin=None):
        """The host loop of the `refinement(iterations, explored)`: from `x0` with the
        constraints' `margin` (`no_margin` if None), or from a saved `state`
        (`RefineState`, resumed where it stopped, its own margin kept), each step's
        smooth measures solved (`value_and_jacobian`) and handed to
        `Refinement.step`, `on_step(state)` called after each, until
        `Refinement.done`; returns the final state, with its history and its best
        iterate feasible on the smooth measures."""
        r = self.refinement(iterations, explored)
        state = r.init(x0, margin) if state is None else state
        while not r.done(state):
            values, parts, jac = self.value_and_jacobian(state.x, state.margin)
            if not (np.all(np.isfinite(values)) and np.all(np.isfinite(jac))):
                raise TuneError(
                    f"tune: a non-finite objective or gradient at gains {self.gains_of(state.x)}; the solve "
                    "diverged (narrow search.span, or check the winch and the preset)")
            state = r.step(state, values, parts, jac)
            if on_step is not None:
                on_step(state)
        return state


def _init(optimizer, x0, constraints: int):
    """A step rule's state at x0 (d,) for `constraints` constraints: optax's
    `init`, or the `TrustRegion`'s."""
    if isinstance(optimizer, TrustRegion):
        return optimizer.init(x0, constraints)
    return optimizer.init(jnp.asarray(x0))


def no_margin() -> np.ndarray:
    """The constraints' margins before any back-off: zeros (3,)."""
    return np.zeros(len(CONSTRAINTS))


def _margin(margin) -> np.ndarray:
    return no_margin() if margin is None else np.asarray(margin, float)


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


def stalled(history, patience: int) -> bool:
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
    `explored` paths: where `Refinement.done` stops it."""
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


class RefineState(eqx.Module):
    """A refinement after `it` steps: a pytree, never modified (`Refinement.step`
    returns the next one), and its own checkpoint (`to_json`, `from_json`)."""

    x: np.ndarray
    """The iterate, log-gain (d,): the point the next step evaluates."""
    opt: optax.OptState | TrustState
    """The step rule's state: Adam's (optax), or the `TrustRegion`'s."""
    lam: np.ndarray
    """The augmented Lagrangian's multipliers, one per constraint."""
    rho: float
    """Its penalty."""
    margin: np.ndarray
    """Added to each constraint's measure (normalised units) in the values the steps
    take (`Tuner.value_and_jacobian`): `no_margin`, or a back-off's (`Tuner.backoff`)."""
    it: int = 0
    """Steps taken."""
    history: tuple = ()
    """One record per step (a dict: iteration, x, objective, violation, lagrangian,
    constraints, feasible), in order: the stopping rules' input and the convergence
    plot's."""
    best: dict | None = None
    """The best iterate feasible on the smooth measures (x, objective, iteration), or None."""
    scale: float | None = None
    """The objective's unit in the augmented Lagrangian: its value at the start (at
    least 1, `objective_scale`; None before the first step), so that the penalty rho
    weighs a constraint's excess against the objective's relative change wherever
    the targets are out of reach (an ss4 objective of 25 against ss3's 2 at the same
    rho left the band's penalty 10 times weaker there, and the iterates oscillated
    about it)."""

    def to_json(self) -> dict:
        """The state as a JSON-ready dict (the optimiser's state as its leaves), which
        `from_json` reads back exactly."""
        leaves = [np.asarray(v).tolist() for v in jax.tree_util.tree_leaves(self.opt)]
        return {"x": np.asarray(self.x).tolist(), "opt": leaves, "lam": np.asarray(self.lam).tolist(),
                "rho": self.rho, "it": self.it, "history": list(self.history), "best": self.best,
                "scale": self.scale, "margin": np.asarray(self.margin).tolist()}

    @classmethod
    def from_json(cls, doc: dict, optimizer: optax.GradientTransformation | TrustRegion) -> "RefineState":
        """The state `to_json` wrote, the step rule's state rebuilt on the structure
        and dtypes of `optimizer`'s (any number of iterations: the schedule's length
        is not in its state)."""
        template = _init(optimizer, np.zeros(len(doc["x"])), len(doc["margin"]))
        treedef = jax.tree_util.tree_structure(template)
        like = jax.tree_util.tree_leaves(template)
        leaves = [(np.asarray if isinstance(t, np.ndarray) else jnp.asarray)(v, dtype=np.asarray(t).dtype)
                  for v, t in zip(doc["opt"], like)]
        return cls(x=np.asarray(doc["x"], float), opt=jax.tree_util.tree_unflatten(treedef, leaves),
                   lam=np.asarray(doc["lam"], float), rho=float(doc["rho"]), margin=np.asarray(doc["margin"], float),
                   it=int(doc["it"]), history=tuple(doc["history"]), best=doc["best"], scale=doc["scale"])


@dataclasses.dataclass(frozen=True)
class Refinement:
    """Adam (optax) on the augmented Lagrangian of the smooth measures, in optax's
    form: `init(x0, margin)` makes a `RefineState`, `step(state, values, parts,
    jacobian)` returns the next from the values and Jacobian at `state.x` (the
    solve, `Tuner.value_and_jacobian`, stays outside), `done(state)` is the
    stopping rule. Neither modifies a state; the host loop reads

        state = r.init(x0, margin)
        while not r.done(state):
            state = r.step(state, *tuner.value_and_jacobian(state.x, state.margin))

    (`Tuner.refine`). The values are the objective then one measure per constraint
    (met at or below `FEASIBLE_TOL`); the Lagrangian is f / scale + sum((max(0, lam +
    rho g)^2 - lam^2) / (2 rho)), its multipliers updated every `every` steps (lam <-
    max(0, lam + rho g)) and rho multiplied by `growth` while a constraint is over.
    `Tuner.refinement` builds the search's."""

    optimizer: optax.GradientTransformation | TrustRegion
    """The step rule (`Tuner.optimizer`): Adam with its step's schedule, or the
    quasi-Newton `TrustRegion`, which updates the multipliers itself (after every
    `every` steps, and at once where its proposed step is short) and stops on its
    own convergence too."""
    iterations: int
    """Steps at most."""
    every: int
    """Steps between the multipliers' updates (the iterations over `search.rounds`)."""
    penalty: float
    """The penalty rho at the start (`search.penalty`)."""
    growth: float
    """rho's factor at each update that finds a constraint over (`search.penalty_growth`)."""
    patience: int = 0
    """Steps without a `PATIENCE_RTOL` gain in the best feasible objective that stop
    it (`stalled`; 0 never)."""
    explored: tuple = ()
    """Earlier starts' paths (`path`): it stops where it joins one (`joined`)."""

    def init(self, x0, margin=None) -> RefineState:
        """The state at `x0` (d,) before any step, with the constraints' `margin`
        (`no_margin` if None; one multiplier per margin)."""
        x0 = np.asarray(x0, float)
        margin = _margin(margin)
        return RefineState(x=x0, opt=_init(self.optimizer, x0, len(margin)), lam=np.zeros(len(margin)),
                           rho=self.penalty, margin=margin)

    def step(self, state: RefineState, values, parts, jacobian) -> RefineState:
        """The state after one step from `state`, given the smooth measures `values`
        (1 + c,) at `state.x`, their `parts` (the members' `cost` and `diverged`,
        for the first step's `objective_scale`) and `jacobian` (1 + c, d); `state`
        is left as it was."""
        values, jac = np.asarray(values), np.asarray(jacobian)
        scale = objective_scale(values[0], parts) if state.scale is None else state.scale
        lam, rho = state.lam, state.rho
        value, grad, mult, _ = lagrangian(values, jac, lam, rho, scale)
        feasible = bool(np.all(values[1:] <= FEASIBLE_TOL))
        record = {
            "iteration": state.it, "x": state.x.tolist(), "objective": float(values[0]),
            "violation": float(np.maximum(values[1:], 0).max()),
            "lagrangian": float(value),
            "constraints": values[1:].tolist(), "feasible": feasible,
        }
        best = state.best
        if feasible and (best is None or values[0] < best["objective"]):
            best = {"x": state.x.tolist(), "objective": float(values[0]), "iteration": state.it}
        it = state.it + 1
        if isinstance(self.optimizer, TrustRegion):
            x, opt, lam, rho = self.optimizer.update(typing.cast(TrustState, state.opt), state.x, values, jac, lam,
                                                     rho, scale, state.it, self.every, self.growth)
        else:
            updates, opt = self.optimizer.update(jnp.asarray(grad), state.opt, jnp.asarray(state.x))
            x = np.asarray(optax.apply_updates(jnp.asarray(state.x), updates))
            if it % self.every == 0:
                lam = mult
                if np.any(values[1:] > FEASIBLE_TOL):
                    rho = rho * self.growth
        return dataclasses.replace(state, x=x, opt=opt, lam=lam, rho=rho, it=it, history=(*state.history, record),
                                   best=best, scale=scale)

    def done(self, state: RefineState) -> bool:
        """Whether the refinement stops at `state`: `iterations` steps taken, stalled
        for `patience` steps (`stalled`), joined an `explored` path (`joined`), or,
        for the `TrustRegion`, converged by its own rule (`TrustRegion.converged`)."""
        return (state.it >= self.iterations or stalled(state.history, self.patience)
                or joined(state, self.explored)
                or (isinstance(self.optimizer, TrustRegion)
                    and self.optimizer.converged(typing.cast(TrustState, state.opt))))
