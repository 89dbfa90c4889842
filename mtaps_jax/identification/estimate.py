"""Weighted nonlinear least squares with uncertainty: the estimator shared by the
record fit (`identify`) and the Table 2 amplitude fit (`fit_table2`).

The problem is `min_u |r(u)|^2` over internal coordinates `u` of the free parameters:
`log(value)` for positive parameters (bounds kept by the reparametrisation, steps
relative), `value / scale` for signed ones. `r` is the residual already divided by
each sample's standard deviation. The minimiser is Levenberg-Marquardt with
forward-mode Jacobians (`jax.jacfwd` through the diffrax solve): the residual has
tens of thousands of entries and a handful of parameters, so forward mode costs one
tangent per parameter where reverse mode would need a backward pass per residual.
It is written here rather than taken from optimistix because optimistix's
`LevenbergMarquardt` linearises the model at every trial point (a full Jacobian, ~30
residual evaluations here, even for a step it then rejects) and offers no test on
the cost's relative decrease; this one evaluates the Jacobian only at accepted
points (docs/identification.md).

Uncertainty is the Gauss-Newton covariance at the optimum, `s^2 (J^T J)^+` with the
residual variance `s^2 = |r|^2 / (m - n)` (the reduced chi-square: 1 when the stated
noise is right and the model fits), taken through the singular value decomposition
of the weighted Jacobian `J = U S V^T`: directions with `S_k < RCOND * S_max` are ones
the data cannot inform; a parameter with weight above `NULL_WEIGHT` in such a
direction is reported unidentifiable (its standard error, interval and covariance
are null, never a falsely tight number).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from .._xla import jit

RCOND = 1e-6
"""Singular values of the weighted Jacobian below RCOND times the largest mark
directions the data cannot inform: 1e-6 leaves a standard error a million times the
best-determined direction's, far beyond any useful interval, yet far above round-off
(~1e-13 relative in float64 for the problems here)."""
NULL_WEIGHT = 0.1
"""A parameter whose component in an uninformed direction exceeds this is named
unidentifiable (a 10 % share makes its interval meaningless)."""
POOR_RELATIVE_SE = 0.5
"""A standard error above half the parameter's natural magnitude is reported as poorly
identified (its 95 % interval spans zero or a factor of ~3). The magnitude of a
positive (log-scaled) parameter is its value; that of a signed (linear) one is its
value or its internal scale, whichever is larger (`natural_magnitude`), so that a
well-determined value near zero (an initial angle of 0 deg) is judged on its scale,
not on itself."""
CI_LEVEL = 0.95
MAX_STEP = 0.7
"""Largest change of each internal coordinate in one step (the step is clipped per
coordinate): a factor of 2 for a log-scaled parameter. A parameter the current data barely inform (a damping over an
early, short horizon) has a tiny diagonal in Marquardt's scaling, and an unlimited
step would throw it decades away, onto a plateau where the log scale's derivative
vanishes and from which it never returns."""


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """One free parameter of a fit.

    `transform` is "log" (positive values; u = log(value)) or "linear"
    (u = value / scale). `unit` is the edge unit the value is reported in, `to_si`
    the factor from that unit to SI (pi/180 for degrees).
    """

    name: str
    start: float  # edge units
    unit: str
    transform: str = "log"
    scale: float = 1.0  # edge units, for "linear"
    to_si: float = 1.0

    def to_internal(self, value: float) -> float:
        if self.transform == "log":
            return math.log(value)
        return value / self.scale

    def from_internal(self, u):
        """Internal coordinate to the value in edge units (traceable)."""
        if self.transform == "log":
            return jnp.exp(u)
        return u * self.scale

    def derivative(self, u: float) -> float:
        """d value / d u at u (edge units)."""
        return math.exp(u) if self.transform == "log" else self.scale

    def natural_magnitude(self, value: float) -> float:
        """The size against which a standard error is judged (`POOR_RELATIVE_SE`):
        |value| for a log-scaled parameter, max(|value|, scale) for a linear one."""
        return abs(value) if self.transform == "log" else max(abs(value), self.scale)


def _same(args):
    return args


_COMPILED: dict = {}
"""Jitted residual and Jacobian per problem structure and number of starts
(`least_squares`'s cache_key)."""


def _print(stream, entry):
    if stream is not None:
        lanes = f"  [{entry['active']} of {entry['starts']} starts active]" if entry.get("starts", 1) > 1 else ""
        print(
            f"  stage {entry['stage']} step {entry['step']:3d}  cost {entry['cost']:.6g}"
            f"  lambda {entry['lambda']:.2g}{lanes}  ({entry['elapsed_s']:.1f} s)",
            file=stream,
            flush=True,
        )


class Solution(NamedTuple):
    """`least_squares`' result: the internal coordinates at the optimum, the residual
    `fn(u, args)` in them, one history entry per Jacobian of the best start, whether its
    last stage met its test and in how many steps, the Jacobian and residual at the
    optimum (of the last stage), and one entry per start (`starts`: its values, the
    cost after the stages all starts share, and its final cost where it went on)."""

    u: np.ndarray
    fn: object
    history: list
    converged: bool
    steps: int
    J: np.ndarray
    r: np.ndarray
    starts: list


VMAP_STARTS = False
"""How a batch of starts is evaluated: False, with the single start's compiled
residual and Jacobian called once per start, all dispatched before any result is
gathered (JAX runs them concurrently on the CPU's cores), so that a multi-start
compiles nothing beyond the single start; True, with the residual and Jacobian
vmapped over the starts, one compiled call per batch size. Measured on the README's
identification example with six starts (docs/identification.md, "Multi-start"): the
vmapped batch runs 14 % faster once compiled but adds ~40 s of compilation, which a
fit in a fresh process (the command line) pays every time."""


def _compiled(fn, n_lanes, cache_key):
    """(residual, Jacobian, vmapped): over a batch of `n_lanes` starts when vmapped,
    else of one start; jitted once per problem structure and batch size
    (`VMAP_STARTS`)."""
    vmapped = VMAP_STARTS and n_lanes > 1
    key = None if cache_key is None else (cache_key, n_lanes if vmapped else 1)
    compiled = None if key is None else _COMPILED.get(key)
    if compiled is None:
        jac = jax.jacfwd(lambda v, args: (fn(v, args),) * 2, has_aux=True)
        if vmapped:
            compiled = (jit(jax.vmap(fn, in_axes=(0, None))), jit(jax.vmap(jac, in_axes=(0, None))), True)
        else:
            compiled = (jit(fn), jit(jac), False)
        if key is not None:
            _COMPILED[key] = compiled
    return compiled


class _Lanes:
    """Levenberg-Marquardt on a batch of starts: per start its point (`u`, (S, n)).
    Residuals and Jacobians of the starts that need them come from one vmapped call
    (every start rides along) or from one call per start (`VMAP_STARTS`)."""

    def __init__(self, u, compiled, coarse, bounds=None):
        self.u = np.array(u, dtype=float)
        self.res, self.jac, self.vmapped = compiled
        self.coarse = coarse
        self.bounds = bounds  # ((n,), (n,)) internal coordinates, or None

    def residuals(self, U, args, which) -> np.ndarray:
        """(S, m) residuals at the points U (S, n), computed for the starts `which`
        (bool (S,)); the others' rows are NaN unless the batch computed them anyway."""
        if self.vmapped:
            return np.array(self.res(jnp.asarray(U), args))
        idx = np.flatnonzero(which)
        out = [self.res(jnp.asarray(U[s]), args) for s in idx]  # dispatched before any is gathered
        r = None
        for s, x in zip(idx, out):
            x = np.asarray(x)
            if r is None:
                r = np.full((U.shape[0], x.size), np.nan)
            r[s] = x
        assert r is not None  # `which` selects at least one start
        return r

    def jacobians(self, U, args, which) -> tuple[np.ndarray, np.ndarray]:
        """((S, m, n) Jacobians, (S, m) residuals) at U for the starts `which`."""
        if self.vmapped:
            J, r = self.jac(jnp.asarray(U), args)
            return np.array(J), np.array(r)
        idx = np.flatnonzero(which)
        out = [self.jac(jnp.asarray(U[s]), args) for s in idx]
        J = r = None
        for s, (Js, rs) in zip(idx, out):
            Js, rs = np.asarray(Js), np.asarray(rs)
            if J is None or r is None:  # both None, or both made
                J, r = np.full((U.shape[0],) + Js.shape, np.nan), np.full((U.shape[0], rs.size), np.nan)
            J[s], r[s] = Js, rs
        assert J is not None and r is not None  # `which` selects at least one start
        return J, r

    def linearise(self, args):
        """Jacobians and residuals of every start at `args` (coarse Jacobians; residuals
        at full accuracy when `coarse` changes the args)."""
        every = np.ones(self.u.shape[0], dtype=bool)
        J, r = self.jacobians(self.u, self.coarse(args), every)
        if self.coarse is not _same:
            r = self.residuals(self.u, args, every)
        return J, r


def _lm_stage(lanes: _Lanes, args, budget, tol, xtol, log, report, stage):
    """One stage of Levenberg-Marquardt (Marquardt's scaling, Nielsen's damping) for
    every start of `lanes` at once; `log(stage, lane, step, cost, lambda)` records each
    Jacobian, `report(stage, steps, cost, lambda, active)` each batched trial. Returns
    (converged, steps, J, r, cost, lambda) per start;
    a start whose solve fails at the stage's beginning gets an infinite cost and stays
    where it is."""
    S = lanes.u.shape[0]
    J, r = lanes.linearise(args)
    finite = np.all(np.isfinite(r), axis=1)
    r0 = np.where(finite[:, None], r, 0.0)
    cost = np.where(finite, np.einsum("sm,sm->s", r0, r0), np.inf)
    lam, nu = np.full(S, 1e-3), np.full(S, 2.0)
    active = finite.copy()
    converged = np.zeros(S, dtype=bool)
    steps = np.zeros(S, dtype=int)
    delta = np.zeros_like(lanes.u)
    tries = np.zeros(S, dtype=int)
    for s in np.flatnonzero(active):
        log(stage, s, 0, cost[s], lam[s])
    while active.any():
        report(stage, steps, cost, lam, active)
        # a trial point for every active start
        for s in np.flatnonzero(active):
            g = J[s].T @ r[s]
            H = J[s].T @ J[s]
            D = np.maximum(np.diag(H), 1e-12 * max(float(np.max(np.diag(H))), 1e-300))
            delta[s] = np.clip(-np.linalg.lstsq(H + lam[s] * np.diag(D), g, rcond=None)[0], -MAX_STEP, MAX_STEP)
            if lanes.bounds is not None:  # a step that would leave the bounds stops on them
                delta[s] = np.clip(lanes.u[s] + delta[s], *lanes.bounds) - lanes.u[s]
        trial = np.where(active[:, None], lanes.u + delta, lanes.u)
        r_new = lanes.residuals(trial, args, active)
        accepted = np.zeros(S, dtype=bool)
        for s in np.flatnonzero(active):
            ok = np.all(np.isfinite(r_new[s]))
            cost_new = float(r_new[s] @ r_new[s]) if ok else np.inf
            predicted = cost[s] - float(np.sum((r[s] + J[s] @ delta[s]) ** 2))
            rho = (cost[s] - cost_new) / predicted if predicted > 0 else -1.0
            if np.isfinite(cost_new) and rho > 1e-4:
                accepted[s] = True
                lam[s] *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu[s] = 2.0
                tries[s] = 0
            else:
                lam[s] *= nu[s]
                nu[s] *= 2.0
                tries[s] += 1
                if tries[s] >= 30:  # no direction lowers the cost: a minimum to round-off
                    converged[s] = True
                    active[s] = False
                    steps[s] += 1
        if not accepted.any():
            continue
        old_cost = cost.copy()
        lanes.u = np.where(accepted[:, None], lanes.u + delta, lanes.u)
        J_new, r_lin = lanes.jacobians(lanes.u, lanes.coarse(args), accepted)
        for s in np.flatnonzero(accepted):
            J[s] = J_new[s]
            r[s] = r_new[s] if lanes.coarse is not _same else r_lin[s]
            cost[s] = float(r[s] @ r[s])
            steps[s] += 1
            improvement = old_cost[s] - cost[s]
            small = np.all(np.abs(delta[s]) <= xtol * (np.abs(lanes.u[s]) + xtol))
            if improvement <= tol * cost[s] or small:
                converged[s] = True
                active[s] = False
            elif steps[s] >= budget:
                active[s] = False
            log(stage, s, int(steps[s]), cost[s], lam[s])
    return converged, steps, J, r, cost, lam


SAME_POINT = 1e-2
"""Two starts have reached the same point when no internal coordinate differs by more
than this (1 % of a log-scaled parameter, a hundredth of a signed one's scale)."""


def _distinct_best(u, cost, keep) -> np.ndarray:
    """Indices of up to `keep` starts of lowest cost that are at distinct points
    (`SAME_POINT`): continuing two starts that the shared stages brought to one point
    would only repeat the work."""
    order = np.argsort(np.where(np.isfinite(cost), cost, np.inf), kind="stable")
    chosen = []
    for s in order:
        if not np.isfinite(cost[s]) and chosen:
            break
        if all(np.max(np.abs(u[s] - u[c])) > SAME_POINT for c in chosen):
            chosen.append(int(s))
        if len(chosen) == keep:
            break
    return np.asarray(chosen)


def least_squares(
    residual,
    free: list[FreeParameter],
    stages: list,
    *,
    max_steps: int = 50,
    stage_steps: int = 15,
    ftol: float = 1e-7,
    stage_ftol: float = 1e-3,
    xtol: float = 1e-8,
    cache_key=None,
    coarse=None,
    progress=sys.stderr,
    starts=None,
    shared_stages: int = 0,
    keep: int = 1,
    bounds=None,
) -> Solution:
    """Minimise |residual(values, args)|^2 over the free parameters by
    Levenberg-Marquardt with Marquardt's diagonal scaling and Nielsen's damping update,
    from one start or from many at once.

    `residual(values, args)` takes a (n,) array of values in edge units (in the order
    of `free`) and returns the weighted residual (m,). `stages` is a list of `args`
    of one structure, solved in turn, each from the previous optimum: a continuation
    (a growing time horizon in `identify`) whose last stage is the full problem.
    A stage stops when an accepted step lowers the cost by less than `ftol` relative
    (`stage_ftol` before the last stage), when the step is below `xtol` in every
    internal coordinate, or after `max_steps` (`stage_steps`) Jacobians.

    `starts` (S, n), values in edge units, gives S starting points (default: one, the
    `free` parameters' own starts). All S go through the first `shared_stages` stages
    together, their residuals and Jacobians evaluated in one batched (vmapped) call;
    the `keep` of lowest cost at distinct points (`SAME_POINT`) then go on through
    the remaining stages, again as one batch, and the lowest final cost wins (`shared_stages=0`: every start goes
    through every stage). A start whose solve fails at a stage's
    beginning drops out (infinite cost); if every start fails, FloatingPointError.

    The Jacobian (forward mode, `jax.jacfwd`: one tangent per free parameter through
    the solve) is evaluated only at accepted points; a trial point costs one residual
    evaluation, and a trial whose solve fails (NaN residual) is rejected like one that
    raises the cost. Both functions compile once per batch size for all stages, and
    once per process for all calls with the same hashable `cache_key`, which must
    determine `residual` and `free` (the data travel in `args`). `coarse(args)`, if
    given, gives the args for the Jacobians of the iterations (e.g. looser solver
    tolerances: a Gauss-Newton direction needs ~1e-3 accuracy); the costs, and the
    Jacobian at the optimum, use `args` themselves.
    """
    coarse = coarse or _same
    if starts is None:
        starts = np.asarray([[f.start for f in free]], dtype=float)
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    if starts.shape[1] != len(free):
        raise ValueError(f"starts has {starts.shape[1]} columns for {len(free)} free parameters")
    u0 = np.array([[f.to_internal(v) for f, v in zip(free, row)] for row in starts])
    shared_stages = min(shared_stages, len(stages) - 1) if starts.shape[0] > 1 else 0
    keep = max(1, min(keep, starts.shape[0]))

    def fn(u, args):
        values = jnp.stack([f.from_internal(u[i]) for i, f in enumerate(free)])
        return residual(values, args)

    t0 = time.perf_counter()
    histories = [[] for _ in range(u0.shape[0])]
    lane_ids = np.arange(u0.shape[0])  # which start each lane of the batch carries
    lanes = None

    def log(stage, s, step, cost, lam):
        assert lanes is not None  # made before the first stage logs
        entry = {"stage": stage, "step": step, "cost": float(cost), "lambda": float(lam),
                 "values": [float(f.from_internal(ui)) for f, ui in zip(free, lanes.u[s])],
                 "elapsed_s": round(time.perf_counter() - t0, 3)}
        histories[int(lane_ids[s])].append(entry)

    shown = set()

    def report(stage, steps, cost, lam, active):
        """One progress line per accepted step of the best active start."""
        live = np.where(active, cost, np.inf)
        b = int(np.argmin(live))
        if (stage, int(lane_ids[b]), int(steps[b])) in shown:
            return
        shown.add((stage, int(lane_ids[b]), int(steps[b])))
        _print(progress, {"stage": stage, "step": int(steps[b]), "cost": float(cost[b]), "lambda": float(lam[b]),
                          "elapsed_s": time.perf_counter() - t0, "active": int(active.sum()), "starts": len(cost)})

    table = [{"values": [float(v) for v in row], "shared_cost": None, "final_cost": None} for row in starts]
    ib = None
    if bounds is not None:
        ib = (np.array([f.to_internal(lo) for f, (lo, _) in zip(free, bounds)]),
              np.array([f.to_internal(hi) for f, (_, hi) in zip(free, bounds)]))
        u0 = np.clip(u0, *ib)
    lanes = _Lanes(u0, _compiled(fn, u0.shape[0], cache_key), coarse, ib)
    converged = steps = cost = J = r = None
    for k, args in enumerate(stages):
        if k == shared_stages and k > 0 and lanes.u.shape[0] > 1:
            assert cost is not None  # from the stages before
            order = _distinct_best(lanes.u, cost, keep)
            for s, c in zip(lane_ids, cost):
                table[int(s)]["shared_cost"] = float(c) if np.isfinite(c) else None
            lane_ids = lane_ids[order]
            lanes = _Lanes(lanes.u[order], _compiled(fn, len(order), cache_key), coarse, ib)
        last = k == len(stages) - 1
        budget, tol = (max_steps, ftol) if last else (stage_steps, stage_ftol)
        converged, steps, J, r, cost, lam = _lm_stage(lanes, args, budget, tol, xtol, log, report, k)
        if not np.any(np.isfinite(cost)):
            raise FloatingPointError(
                "the model fails to solve at the starting point; start closer to plausible values"
            )
    assert converged is not None and steps is not None and cost is not None  # stages is not empty
    assert J is not None and r is not None
    for s, c in zip(lane_ids, cost):
        table[int(s)]["final_cost"] = float(c) if np.isfinite(c) else None
        if shared_stages == 0:
            table[int(s)]["shared_cost"] = None
    b = int(np.argmin(cost))
    u = lanes.u[b]
    J, r = J[b], r[b]
    if coarse is not _same:  # the covariance needs the Jacobian at full accuracy
        which = np.arange(lanes.u.shape[0]) == b
        Jb, rb = lanes.jacobians(lanes.u, stages[-1], which)
        J, r = Jb[b], rb[b]
    best = int(lane_ids[b])
    entry = {"stage": len(stages) - 1, "step": int(steps[b]), "cost": float(cost[b]), "lambda": float(lam[b]),
             "values": [float(f.from_internal(ui)) for f, ui in zip(free, u)],
             "elapsed_s": round(time.perf_counter() - t0, 3)}
    last_entry = histories[best][-1] if histories[best] else None
    if last_entry is None or (last_entry["cost"], last_entry["values"]) != (entry["cost"], entry["values"]):
        histories[best].append(entry)  # the optimum, unless its last Jacobian's entry already is
    table[best]["best"] = True
    return Solution(u, fn, histories[best], bool(converged[b]), int(steps[b]), J, r, table)


def uncertainty(J, r, u_opt, free: list[FreeParameter], *, fixed_sigma: bool = False):
    """Estimates, standard errors, intervals, correlation and the Jacobian's spectrum
    at the optimum `u_opt` (see the module docstring). `fixed_sigma` uses the stated
    standard deviations as they are (s^2 = 1), for problems without residual degrees
    of freedom (Table 2's eight amplitudes)."""
    u = np.asarray(u_opt)
    m, n = J.shape
    cost = float(r @ r)
    dof = m - n
    reduced_chi2 = cost / dof if dof > 0 else None
    s2 = 1.0 if fixed_sigma or reduced_chi2 is None else reduced_chi2
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    s_max = float(S[0]) if S.size else 0.0
    threshold = RCOND * s_max
    good = S > threshold
    null_dirs = Vt[~good]
    names = [f.name for f in free]
    unident = np.zeros(n, dtype=bool)
    if null_dirs.size:
        unident = np.any(np.abs(null_dirs) > NULL_WEIGHT, axis=0)
    inv = np.where(good, 1.0 / np.where(good, S, 1.0) ** 2, 0.0)
    cov_u = s2 * (Vt.T * inv) @ Vt
    se_u = np.sqrt(np.clip(np.diag(cov_u), 0.0, None))
    quant = float(stats.t.ppf(0.5 + CI_LEVEL / 2, dof)) if dof > 0 and not fixed_sigma else float(
        stats.norm.ppf(0.5 + CI_LEVEL / 2)
    )
    estimates, warnings = {}, []
    for i, f in enumerate(free):
        value = float(f.from_internal(u[i]))
        if unident[i]:
            se = lo = hi = None
        else:
            se = abs(f.derivative(float(u[i]))) * float(se_u[i])
            lo = float(f.from_internal(u[i] - quant * se_u[i]))
            hi = float(f.from_internal(u[i] + quant * se_u[i]))
        status = "unidentifiable" if unident[i] else "identified"
        if se is not None and se > POOR_RELATIVE_SE * f.natural_magnitude(value):
            status = "poorly identified"
        finite = lambda x: x if x is not None and math.isfinite(x) else None  # noqa: E731
        estimates[f.name] = {
            "value": value,
            "unit": f.unit,
            "start": f.start,
            "se": finite(se),
            # a bound beyond float range (exp of a huge log-interval) is unbounded: null
            "ci95": None if lo is None else [finite(lo), finite(hi)],
            "transform": f.transform,
            "status": status,
        }
    d = np.sqrt(np.diag(cov_u))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_u / np.outer(d, d)
    corr[unident, :] = np.nan
    corr[:, unident] = np.nan
    directions = []
    for k in np.flatnonzero(~good):
        v = Vt[k]
        directions.append({
            "singular_value": float(S[k]),
            "combination": {names[i]: round(float(v[i]), 4) for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.01},
        })
    bad = [nm for nm, x in zip(names, unident) if x]
    if bad:
        warnings.append(
            "the data cannot identify " + ", ".join(bad)
            + f" (weighted Jacobian singular values below {RCOND:g} x the largest); "
            "fix them, or add records that excite them"
        )
    poor = [nm for nm, e in estimates.items() if e["status"] == "poorly identified"]
    if poor:
        warnings.append(
            "poorly identified (standard error above "
            f"{POOR_RELATIVE_SE:.0%} of the value, or of the internal scale for a signed parameter "
            "near zero): " + ", ".join(poor)
        )
    # Covariance in edge units by the delta method: d value / d u per parameter.
    deriv = np.array([f.derivative(float(ui)) for f, ui in zip(free, u)])
    cov_edge = cov_u * np.outer(deriv, deriv)

    def matrix(c):
        c = np.array(c, dtype=float)
        c[unident, :] = np.nan
        c[:, unident] = np.nan
        return [[float(x) if np.isfinite(x) else None for x in row] for row in c]

    report = {
        "estimates": estimates,
        "correlation": {
            "names": names,
            "matrix": [[None if not np.isfinite(c) else round(float(c), 6) for c in row] for row in corr],
        },
        "jacobian": {
            "coordinates": "internal (log of positive parameters, value/scale of signed ones)",
            "singular_values": [float(s) for s in S],
            "rcond": RCOND,
            "threshold": threshold,
            "rank": int(good.sum()),
            "uninformed_directions": directions,
        },
        "covariance": {
            "names": names,
            "internal": matrix(cov_u),
            "internal_coordinates": [
                "log(value)" if f.transform == "log" else f"value / {f.scale:g} {f.unit}" for f in free
            ],
            "edge": matrix(cov_edge),
            "edge_units": [f.unit for f in free],
            "scaled_by_residual_variance": not (fixed_sigma or reduced_chi2 is None),
        },
        # the reduced chi-square |r|^2 / (m - n), whether or not it scales the covariance
        "residual_variance": reduced_chi2,
        "sigma": "stated (s^2 = 1)" if fixed_sigma or dof <= 0 else "scaled by the residual variance",
        "cost": cost,
        "residuals": m,
        "dof": dof,
        "t_quantile": quant,
        "warnings": warnings,
    }
    return report
