"""The refinement's quasi-Newton trust-region rule (mtaps_jax.tuning.trust), on problems
whose answers are known: the subproblem against a brute-force minimisation on its
region, the damped BFGS update's secant and positive definiteness, a constrained
quadratic's optimum and multiplier, Rosenbrock's valley with the Lagrangian falling at
every accepted step, and its state's checkpoint."""

import json
import math

import jax
import numpy as np
import pytest

from mtaps_jax.tuning import problem as TP
from mtaps_jax.tuning import search as TS
from mtaps_jax.tuning import trust as TR

jax.config.update("jax_enable_x64", True)

SUBPROBLEM_RTOL = 1e-6
"""The exact subproblem's model value against the best of a 200,000-point polar grid
on the region: the grid's spacing (2 pi / 2000 in angle, radius / 100) leaves the
grid's best a relative 1e-5 above the true minimum at worst, never below it."""
OPTIMUM_ATOL = 1e-4
"""The quadratic's optimum and multiplier at the rule's own convergence: it stops with
the constraint within `trust.FEASIBILITY_TOL` (1e-4), approached from outside, and
its step under `trust.STEP_TOL`; measured 3e-7 in x and 6e-6 in the multiplier."""
QUADRATIC_STEPS = 15
"""Steps the rule may take on the quadratic (measured 6 to 10; Adam takes 200 to reach
1e-3 there, tests/test_tuning.py)."""
ROSENBROCK_STEPS = 80
"""Steps on Rosenbrock's function from (-1.2, 1), the textbook start, with the radius
capped at 0.5 below `trust.MAX_RADIUS`: measured 50 (44 accepted); BFGS with a line
search takes about 35 evaluations there (Nocedal and Wright, Section 6.4)."""
ROSENBROCK_ATOL = 1e-3
"""Its last iterate against the minimum (1, 1): the rule stops once its steps fall
under `trust.STEP_TOL` (2e-3); measured 3.3e-5."""


def _quadratic(x, margin):
    """f = |x - (1, 2)|^2 under x1 + x2 - 1 + margin <= 0, as tests/test_tuning.py's."""
    target = np.array([1.0, 2.0])
    f = float(np.sum((x - target) ** 2))
    values = np.array([f, x[0] + x[1] - 1.0 + margin[0]])
    return values, {"cost": np.array([f]), "diverged": np.array([False])}, np.stack([2 * (x - target), np.ones(2)])


def _rosenbrock(x, margin):
    """Rosenbrock's function under a constraint that never binds (x1 <= 5)."""
    f = float(100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2)
    grad = np.array([-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)])
    return (np.array([f, x[0] - 5.0 + margin[0]]), {"cost": np.array([f]), "diverged": np.array([False])},
            np.stack([grad, np.array([1.0, 0.0])]))


def _refinement(iterations=200, every=20, radius=0.1 * math.sqrt(2)):
    return TS.Refinement(TR.TrustRegion(radius=radius), iterations, every, penalty=10.0, growth=2.0)


def test_every_proposed_step_lies_in_its_region_and_the_radius_is_capped():
    r = _refinement(radius=10.0)  # a first radius past the cap
    states = _run(r, r.init(np.zeros(2), np.array([0.0])), problem=_rosenbrock)
    assert float(states[0].opt.radius) == TR.MAX_RADIUS
    for s in states[1:]:
        assert float(s.opt.radius) <= TR.MAX_RADIUS
        assert np.linalg.norm(s.x - s.opt.x) <= float(s.opt.radius) * (1 + 1e-12)


def _run(refinement, state, problem=_quadratic, steps=None):
    states = [state]
    while not refinement.done(states[-1]) and (steps is None or len(states) <= steps):
        states.append(refinement.step(states[-1], *problem(states[-1].x, states[-1].margin)))
    return states


@pytest.mark.parametrize("seed", range(4))
def test_the_subproblem_s_step_minimises_the_model_on_its_region(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, 2))
    h = a @ a.T + 0.05 * np.eye(2)
    g = rng.normal(size=2)
    model = lambda d: g @ d + 0.5 * d @ h @ d  # noqa: E731
    newton = -np.linalg.solve(h, g)
    for radius in (0.5 * np.linalg.norm(newton), 0.1 * np.linalg.norm(newton), 2.0 * np.linalg.norm(newton)):
        d = TR.subproblem(g, h, radius)
        assert np.linalg.norm(d) <= radius * (1 + 1e-12)
        r, t = np.meshgrid(np.linspace(0, radius, 101), np.linspace(0, 2 * np.pi, 2001))
        grid = np.stack([r * np.cos(t), r * np.sin(t)], -1).reshape(-1, 2)
        best = np.min(np.einsum("i,ni->n", g, grid) + 0.5 * np.einsum("ni,ij,nj->n", grid, h, grid))
        assert model(d) <= best + SUBPROBLEM_RTOL * abs(best)
        if radius > np.linalg.norm(newton):
            np.testing.assert_allclose(d, newton, rtol=1e-12)  # the Newton step where it fits


def test_the_damped_bfgs_update_keeps_the_secant_and_stays_positive_definite():
    rng = np.random.default_rng(3)
    b = np.eye(3) * 2.0
    s = rng.normal(size=3)
    y = 3.0 * s + 0.1 * rng.normal(size=3)  # positive curvature: the plain BFGS update, its secant B s = y
    np.testing.assert_allclose(TR.bfgs(b, s, y, first=False) @ s, y, rtol=1e-12)
    scaled = TR.bfgs(b, s, y, first=True)  # the identity scaled by y'y / s'y first, then the same secant
    np.testing.assert_allclose(scaled @ s, y, rtol=1e-12)
    assert not np.allclose(scaled, TR.bfgs(b, s, y, first=False))
    negative = TR.bfgs(b, s, -y, first=False)  # negative curvature, as across a kink: damped, still definite
    assert np.all(np.linalg.eigvalsh(negative) > 0)
    assert s @ negative @ s == pytest.approx(TR.DAMPING * s @ b @ s, rel=1e-12)  # Powell's r: s'r = 0.2 s'Bs
    np.testing.assert_array_equal(TR.bfgs(b, np.zeros(3), y, first=False), b)


@pytest.mark.parametrize("margin, optimum", [(0.0, [0.0, 1.0]), (0.5, [-0.25, 0.75]), (1.5, [-0.75, 0.25])])
def test_the_trust_region_finds_a_quadratic_s_constrained_optimum_in_a_few_steps(margin, optimum):
    """The quadratic's optimum is the target's projection on the line, its multiplier
    2 (1 - x1) / 5 (the objective over its start's value, 5); the rule stops on its
    own convergence, long before the iterations' cap."""
    r = _refinement()
    last = _run(r, r.init(np.zeros(2), np.array([margin])))[-1]
    assert last.it <= QUADRATIC_STEPS and r.optimizer.converged(last.opt)
    np.testing.assert_allclose(last.x, optimum, atol=OPTIMUM_ATOL)
    assert last.lam[0] == pytest.approx(2 * (1 - optimum[0]) / 5.0, abs=OPTIMUM_ATOL)
    assert last.history[-1]["constraints"][0] <= TR.FEASIBILITY_TOL


def test_accepted_steps_lower_the_lagrangian_and_rosenbrock_s_valley_is_followed_to_its_minimum():
    """On Rosenbrock's function (the constraint inactive: the Lagrangian is the
    objective over its start's value), every accepted step lowers it (the trust
    region's guarantee), rejected ones shrink the radius, and the minimum (1, 1) is
    reached."""
    r = _refinement(iterations=ROSENBROCK_STEPS, radius=0.5)
    states = _run(r, r.init(np.array([-1.2, 1.0]), np.zeros(1)), problem=_rosenbrock)
    last = states[-1]
    assert r.optimizer.converged(last.opt) and last.it < ROSENBROCK_STEPS
    np.testing.assert_allclose(last.x, [1.0, 1.0], atol=ROSENBROCK_ATOL)
    accepted = [s.opt for s in states[1:]]
    for a, b in zip(accepted, accepted[1:]):
        if int(b.accepted) > int(a.accepted):
            assert b.values[0] < a.values[0]
        else:  # rejected: the point kept, the radius shrunk
            np.testing.assert_array_equal(b.x, a.x)
            assert float(b.radius) < float(a.radius)
    assert any(int(b.accepted) == int(a.accepted) for a, b in zip(accepted, accepted[1:]))  # it did reject


def test_a_trust_region_refinement_resumes_from_its_json():
    """`RefineState.to_json` / `from_json` with the trust region's state: every leaf
    comes back with its value and dtype, and the steps from it are those from the
    saved state."""
    r = _refinement(every=3)
    saved = _run(r, r.init(np.zeros(2), np.array([0.5])), steps=4)[-1]
    back = TS.RefineState.from_json(json.loads(json.dumps(saved.to_json())), r.optimizer)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(saved)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(saved)):
        assert np.asarray(a).dtype == np.asarray(b).dtype and np.array_equal(a, b)
    assert _run(r, back)[-1].to_json() == _run(r, saved)[-1].to_json()


def test_the_step_rule_is_chosen_by_name():
    tuner_rule = TP.Search(step_rule="trust-region")
    assert TP.Problem(search=tuner_rule).search.step_rule == "trust-region"
    with pytest.raises(TP.ParameterError, match=r"search.step_rule = 'newton'; choose from adam, trust-region"):
        TP.Problem(search=TP.Search(step_rule="newton"))
