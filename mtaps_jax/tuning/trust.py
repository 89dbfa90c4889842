"""The refinement's quasi-Newton step rule (`search.step_rule = "trust-region"`): a
trust-region step on the augmented Lagrangian of the smooth measures, its model's
Hessian the Lagrangian's by damped BFGS plus the penalty's Gauss-Newton term, each
step judged by the Lagrangian it achieved against the one its model predicted.
docs/tuning.md, "Search".

Every step of the refinement costs a solve of the whole robust batch with its
derivatives (`Tuner.value_and_jacobian`): with 2 to 4 gains, what matters is how few
steps reach the optimum, not the step's arithmetic. Adam, the search's other rule,
takes steps of a length its schedule sets; this rule takes the model's minimiser in
a region whose radius follows how well the model predicted the last step (Nocedal
and Wright, Numerical Optimization, 2nd ed., Algorithm 4.1; the trust-region
subproblem solved exactly, Section 4.3; Powell's damped BFGS update, Procedure 18.2).
The host's NumPy on d <= 4: nothing here is traced."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

ACCEPT_RATIO = 1e-4
"""A step is kept when the Lagrangian it achieved fell by more than this share of the
fall its model predicted (Nocedal and Wright's eta, in [0, 1/4)): a rejected step
costs a whole batch's solve, so any real decrease is kept, and the radius shrinks
where the prediction was poor."""
SHRINK_BELOW, GROW_ABOVE = 0.25, 0.75
"""Achieved over predicted decrease below which the radius shrinks to a quarter of the
step, above which (on a step at the region's edge) it doubles (Algorithm 4.1)."""
MAX_RADIUS = 2.0
"""The radius's cap, log-gain: a factor e^2 = 7.4 in one gain, a third of the
screen's span (0.1 to 30 times the preset's)."""
MIN_RADIUS = 1e-3
"""A refinement whose radius fell below this (0.1 % in the gains) stops: its model can
no longer find a decrease it can trust."""
STEP_TOL = 2e-3
"""A proposed step shorter than this (log-gain, 0.2 % in the gains) from a point that
meets every constraint ends the refinement: the gains have converged well inside
the verification's resolution."""
SHORT_STEP = 2e-2
"""A proposed step shorter than this (2 % in the gains) updates the multipliers at
once, rather than at the round's end, and the step is proposed again: the inner
minimisation has converged, and what moves the iterate on is the multipliers."""
FEASIBILITY_TOL = 1e-4
"""A constraint's measure (normalised units: 0.24 N of the full-scale band's 2,354 N)
at or below this counts as met for the rule's own decisions (rho's growth, its
convergence); the refinement's best feasible iterate still needs it at or below 0.
An iterate converging on an active constraint approaches it from outside."""
PROGRESS = 0.25
"""rho grows at a multiplier update where the violation has not fallen to this share
of the last update's (Nocedal and Wright's Framework 17.3 in its usual form)."""
DAMPING = 0.2
"""Powell's damping: the BFGS update's curvature s'r is kept at least this share of
s'Bs, so that the Hessian's estimate stays positive definite across the
Lagrangian's kinks (a constraint that turns active or inactive)."""


class TrustState(NamedTuple):
    """The rule's state between steps (the `RefineState.opt` of its refinements): the
    accepted iterate and its values and Jacobian, the Hessian's estimate, the radius,
    and what the model predicted for the step under evaluation. Host arrays, saved
    and read back with the refinement's state."""

    x: np.ndarray
    """The accepted iterate, log-gain (d,); meaningless while `accepted` is 0."""
    values: np.ndarray
    """Its values (1 + c,): objective, then one measure per constraint."""
    jacobian: np.ndarray
    """Their Jacobian (1 + c, d)."""
    hessian: np.ndarray
    """The damped-BFGS estimate of the Lagrangian's Hessian without the penalty's
    Gauss-Newton term (d, d), in the objective's scaled units."""
    radius: np.ndarray
    """The trust region's radius, log-gain (Euclidean)."""
    predicted: np.ndarray
    """The model's predicted fall of the Lagrangian over the step now evaluated."""
    accepted: np.ndarray
    """Iterates accepted so far; 0 before the first step."""
    proposed: np.ndarray
    """The length of the step now evaluated (log-gain); inf before the first."""
    updates: np.ndarray
    """BFGS updates so far: the first is preceded by the identity's scaling."""
    violation: np.ndarray
    """The largest constraint violation at the last multiplier update (inf before it)."""


def lagrangian(values, jacobian, lam, rho, scale):
    """The augmented Lagrangian f / scale + sum((max(0, lam + rho g)^2 - lam^2) /
    (2 rho)) at values (1 + c,), its gradient from jacobian (1 + c, d), the
    multipliers' estimate max(0, lam + rho g) and the penalty's Gauss-Newton
    Hessian rho sum_active grad g grad g' (d, d)."""
    values, jacobian = np.asarray(values, float), np.asarray(jacobian, float)
    g, jg = values[1:], jacobian[1:]
    mult = np.maximum(0.0, lam + rho * g)
    value = values[0] / scale + float(((mult**2 - lam**2) / (2 * rho)).sum())
    grad = jacobian[0] / scale + mult @ jg
    active = (lam + rho * g) > 0
    return value, grad, mult, rho * jg[active].T @ jg[active]


def multipliers(values, lam, rho: float, growth: float, before: float):
    """The augmented Lagrangian's multiplier update at values (1 + c,): lam <- max(0,
    lam + rho g), rho times `growth` where the largest violation is over
    `FEASIBILITY_TOL` and has not fallen to `PROGRESS` of the one at the last update,
    `before` (Nocedal and Wright, Framework 17.3): (lam, rho, the violation)."""
    g = np.asarray(values, float)[1:]
    violation = float(np.max(g, initial=0.0))
    grow = violation > FEASIBILITY_TOL and violation > PROGRESS * before
    return np.maximum(0.0, lam + rho * g), rho * growth if grow else rho, violation


def _proposal(values, jacobian, lam, rho, scale, hessian, radius):
    """The model's step from the point of (values, jacobian) and its predicted fall."""
    _, grad, _, gauss_newton = lagrangian(values, jacobian, lam, rho, scale)
    h = hessian + gauss_newton
    d = subproblem(grad, h, radius)
    return d, -(float(grad @ d) + 0.5 * float(d @ h @ d))


def subproblem(grad, hessian, radius: float) -> np.ndarray:
    """The exact minimiser d of grad'd + d'Hd/2 over |d| <= radius for a positive
    definite H (d, d): the Newton step where it fits, else the step (H + mu I)^-1
    (-grad) on the region's edge, mu found by bisection (|d(mu)| falls monotonically
    in mu; Nocedal and Wright, Theorem 4.1)."""
    lam, q = np.linalg.eigh(hessian)
    gq = q.T @ grad
    step = lambda mu: -q @ (gq / (lam + mu))  # noqa: E731
    d = step(0.0)
    if np.linalg.norm(d) <= radius:
        return d
    lo, hi = 0.0, float(np.linalg.norm(grad)) / radius  # |d(hi)| <= |grad| / (lam_min + hi) <= radius
    for _ in range(100):  # to rounding: 2^-100 of the bracket
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(step(mid)) > radius:
            lo = mid
        else:
            hi = mid
    return step(hi)


def bfgs(hessian, s, y, first: bool) -> np.ndarray:
    """Powell's damped BFGS update of `hessian` (d, d) by the step s and the gradient's
    change y (Procedure 18.2), the first update preceded by the scaling y'y / s'y of
    the identity (Nocedal and Wright, Eq. 6.20) where s'y > 0; unchanged for a step
    of no length."""
    if float(s @ s) == 0.0:
        return hessian
    if first and float(s @ y) > 0:
        hessian = float(y @ y) / float(s @ y) * np.eye(len(s))
    bs = hessian @ s
    sbs, sy = float(s @ bs), float(s @ y)
    theta = 1.0 if sy >= DAMPING * sbs else (1 - DAMPING) * sbs / (sbs - sy)
    r = theta * y + (1 - theta) * bs
    return hessian - np.outer(bs, bs) / sbs + np.outer(r, r) / float(s @ r)


@dataclasses.dataclass(frozen=True)
class TrustRegion:
    """The quasi-Newton trust-region rule, in the refinement's place of Adam: `init`
    its state, `update` the next iterate and the multipliers from the values and
    Jacobian at the last, `converged` its own stopping rule (`Refinement` calls
    them)."""

    radius: float
    """The first radius, log-gain (at most `MAX_RADIUS`): the search's learning rate
    times sqrt(d), the length of Adam's first step."""

    def init(self, x0, constraints: int) -> TrustState:
        d = len(np.asarray(x0))
        return TrustState(x=np.zeros(d), values=np.zeros(1 + constraints), jacobian=np.zeros((1 + constraints, d)),
                          hessian=np.eye(d), radius=np.asarray(min(float(self.radius), MAX_RADIUS)), predicted=np.asarray(0.0),
                          accepted=np.asarray(0), proposed=np.asarray(math.inf), updates=np.asarray(0),
                          violation=np.asarray(math.inf))

    def update(self, s: TrustState, x, values, jacobian, lam, rho: float, scale: float, it: int, every: int,
               growth: float):
        """The next iterate (d,), the rule's state, the multipliers and rho after the
        evaluation (values, jacobian) at x, the step's index `it` (the multipliers
        update after every `every` steps, rho growing by `growth` while a constraint
        is over, and at once where the proposed step is short)."""
        x, values, jacobian = np.asarray(x, float), np.asarray(values, float), np.asarray(jacobian, float)
        hessian, radius, updates = np.asarray(s.hessian, float), float(s.radius), int(s.updates)
        if int(s.accepted) == 0:
            accept = True
        else:
            base, _, mult, _ = lagrangian(s.values, s.jacobian, lam, rho, scale)
            new, _, _, _ = lagrangian(values, jacobian, lam, rho, scale)
            ratio = (base - new) / max(float(s.predicted), 1e-300)
            step = x - s.x
            y = (jacobian[0] - s.jacobian[0]) / scale + mult @ (jacobian[1:] - s.jacobian[1:])
            hessian = bfgs(hessian, step, y, first=int(s.updates) == 0)
            updates += 1
            accept = bool(np.isfinite(new) and ratio > ACCEPT_RATIO)
            length = float(np.linalg.norm(step))
            if not accept or ratio < SHRINK_BELOW:
                radius = SHRINK_BELOW * length
            elif ratio > GROW_ABOVE and length >= 0.99 * radius:
                radius = min(2 * radius, MAX_RADIUS)
        bx, bv, bj = (x, values, jacobian) if accept else (np.asarray(s.x), np.asarray(s.values), np.asarray(s.jacobian))
        if int(s.accepted) == 0:  # no curvature seen yet: a gradient step to the region's edge
            _, grad, _, _ = lagrangian(bv, bj, lam, rho, scale)
            hessian = max(float(np.linalg.norm(grad)) / radius, 1e-12) * np.eye(len(x))
        lam = np.asarray(lam, float)
        rounds, violation = (it + 1) % every == 0, float(s.violation)
        if rounds:
            lam, rho, violation = multipliers(bv, lam, rho, growth, violation)
        d, predicted = _proposal(bv, bj, lam, rho, scale, hessian, radius)
        if not rounds and np.linalg.norm(d) < SHORT_STEP:  # the inner minimisation has converged
            lam, rho, violation = multipliers(bv, lam, rho, growth, violation)
            d, predicted = _proposal(bv, bj, lam, rho, scale, hessian, radius)
        state = TrustState(x=bx, values=bv, jacobian=bj, hessian=hessian, radius=np.asarray(radius),
                           predicted=np.asarray(predicted), accepted=np.asarray(int(s.accepted) + int(accept)),
                           proposed=np.asarray(float(np.linalg.norm(d))), updates=np.asarray(updates),
                           violation=np.asarray(violation))
        return bx + d, state, lam, rho

    def converged(self, s: TrustState) -> bool:
        """Whether the rule has nothing left to do: its radius under `MIN_RADIUS`, or its
        proposed step under `STEP_TOL` from an accepted point that meets every
        constraint to `FEASIBILITY_TOL`."""
        if int(s.accepted) == 0:
            return False
        feasible = bool(np.all(np.asarray(s.values)[1:] <= FEASIBILITY_TOL))
        return float(s.radius) < MIN_RADIUS or (float(s.proposed) < STEP_TOL and feasible)
