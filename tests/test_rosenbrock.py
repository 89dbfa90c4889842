"""The Rosenbrock solvers (`mtaps_jax.model.rosenbrock`: the W-method Ros34PW2 and Rodas5P):
their order on problems with known solutions, their stability on a stiff one, and on
the model their accuracy, derivatives and batches against reference solves by other
means."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.model.rosenbrock import Rodas5P, Ros34PW2, _lu, _lu_solve

ACCURACY_DEG = 1e-3
"""docs/performance.md's accuracy: the four angles within 1e-3 deg of a reference solve."""
ORDER_SLACK = 0.3
"""A measured convergence rate counts as order 3 from 2.7 up: halving the step over
four refinements, the rate of a third-order method sits within a few hundredths of 3
once the error is well above round-off."""
DERIVATIVE_RTOL = 1e-3
"""docs/performance.md's accuracy for a gradient or Jacobian (relative, 2-norm)."""
REFERENCE = m.SolverConfig("dopri8", rtol=1e-12, atol=1e-14, max_steps=400_000)


def _oscillator(omega, zeta, force, freq):
    """q'' = -omega^2 q - 2 zeta omega q' + force cos(freq t): its field, and the exact
    solution from rest as a function of t (homogeneous part plus the particular one)."""

    def field(t, y, args):
        return jnp.stack([y[1], -omega**2 * y[0] - 2 * zeta * omega * y[1] + force * jnp.cos(freq * t)])

    h = force / complex(omega**2 - freq**2, 2 * zeta * omega * freq)  # particular: Re(h e^{i freq t})
    a, b = h.real, h.imag
    wd = omega * math.sqrt(1 - zeta**2)
    c1 = -a  # q(0) = 0
    c2 = (zeta * omega * c1 + b * freq) / wd  # q'(0) = 0

    def exact(t):
        t = np.asarray(t)
        decay = np.exp(-zeta * omega * t)
        return decay * (c1 * np.cos(wd * t) + c2 * np.sin(wd * t)) + a * np.cos(freq * t) - b * np.sin(freq * t)

    return field, exact


CHECK_TIMES = (1.0, 2.0, 3.0, 4.0)
"""Where the fixed-step errors are read: step ends for every step count used (multiples
of 4 over 4 s), so that no interpolation enters; the largest of the four is the error,
since the error at one time can pass through zero as the step shrinks."""


def _fixed_step_errors(field, y0, exact, steps, solver=Ros34PW2, times=CHECK_TIMES, **fields):
    errors = []
    for n in steps:
        sol = diffrax.diffeqsolve(diffrax.ODETerm(field), solver(positions=1, **fields), 0.0, 4.0, 4.0 / n, y0,
                                  saveat=diffrax.SaveAt(ts=jnp.array(times)), max_steps=n + 1)
        errors.append(float(jnp.max(jnp.abs(sol.ys[:, 0] - exact))))
    return np.array(errors)


def _rates(errors):
    return np.log2(errors[:-1] / errors[1:])


def test_order_three_on_a_forced_oscillator():
    field, exact = _oscillator(omega=3.0, zeta=0.05, force=2.0, freq=1.3)
    errors = _fixed_step_errors(field, jnp.zeros(2), exact(np.array(CHECK_TIMES)), [40, 80, 160, 320, 640])
    assert np.all(_rates(errors) > 3 - ORDER_SLACK), (errors, _rates(errors))


RODAS_ORDER_SLACK = 0.5
"""Rodas5P's rates count as order 5 from 4.5 up: measured 4.73, 4.73 and 4.98 on the
pendulum over 40 to 320 steps, nearing 5 as the step shrinks; 5.9 to 6.7 at the
oscillator's step ends (a linear problem's global error can converge faster than the
method's order) and 4.6 to 5.4 between them (the dense output's local error, h^5)."""
DENSE_TIMES = (0.3, 1.7, 2.9, 3.55)
"""Save times inside steps for every step count used (none a multiple of 1/32 s, the
finest step), so that only the dense output gives them."""


def test_rodas5p_order_five_at_step_ends_and_between_them():
    """Rodas5P on the forced oscillator: fifth order where steps end, and between them
    too, where the error is the global error plus the dense output's local error
    (order 4, `model.rosenbrock._RodasInterpolation`: h^5); a third-order interpolant
    (cubic Hermite) measured rates of 3.8 to 4.1 there."""
    field, exact = _oscillator(omega=3.0, zeta=0.05, force=2.0, freq=1.3)
    steps = [16, 32, 64, 128]
    ends = _fixed_step_errors(field, jnp.zeros(2), exact(np.array(CHECK_TIMES)), steps, solver=Rodas5P)
    assert np.all(_rates(ends) > 5 - RODAS_ORDER_SLACK), (ends, _rates(ends))
    inside = _fixed_step_errors(field, jnp.zeros(2), exact(np.array(DENSE_TIMES)), steps, solver=Rodas5P,
                                times=DENSE_TIMES)
    assert np.all(_rates(inside) > 5 - RODAS_ORDER_SLACK), (inside, _rates(inside))


def _pendulum(forcing):
    """A damped pendulum, forced by `forcing` cos(2 t), from 1.2 rad at rest: its field,
    initial state and a tight reference at CHECK_TIMES."""

    def field(t, y, args):
        return jnp.stack([y[1], -9.81 * jnp.sin(y[0]) - 0.1 * y[1] + forcing * jnp.cos(2.0 * t)])

    y0 = jnp.array([1.2, 0.0])
    ref = diffrax.diffeqsolve(diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, 4.0, 1e-3, y0,
                              saveat=diffrax.SaveAt(ts=jnp.array(CHECK_TIMES)),
                              stepsize_controller=diffrax.PIDController(rtol=1e-13, atol=1e-14), max_steps=100_000)
    return field, y0, ref.ys[:, 0]


def test_rodas5p_order_five_on_a_pendulum():
    """A nonlinear, non-autonomous field, where the method's order conditions (not
    only the linear ones) show: Rodas5P needs its exact Jacobian, computed at every
    step."""
    field, y0, ref = _pendulum(forcing=0.5)
    errors = _fixed_step_errors(field, y0, ref, [40, 80, 160, 320], solver=Rodas5P)
    assert np.all(_rates(errors) > 5 - RODAS_ORDER_SLACK), (errors, _rates(errors))


@pytest.mark.parametrize("every", [1, 1_000_000])
def test_order_three_with_a_fresh_or_a_stale_jacobian(every):
    """A W-method's order holds for any W: the pendulum with W refreshed every step,
    and with W from the first step only."""
    field, y0, ref = _pendulum(forcing=0.0)
    errors = _fixed_step_errors(field, y0, ref, [80, 160, 320, 640], jacobian_every=every)
    assert np.all(_rates(errors) > 3 - ORDER_SLACK), (errors, _rates(errors))


@pytest.mark.parametrize("solver", [Ros34PW2, Rodas5P])
def test_stiff_mode_takes_the_slow_motions_steps(solver):
    """A 1,000 rad/s mode with 1 % damping under slow forcing, started on the forced
    response: an explicit solver's step is bound by the fast mode (h omega of a few),
    the Rosenbrock-W solver's by the slow response, which it follows within the
    tolerance."""
    omega, zeta, force, freq = 1000.0, 0.01, 1000.0**2, 1.0

    def field(t, y, args):
        return jnp.stack([y[1], -omega**2 * y[0] - 2 * zeta * omega * y[1] + force * jnp.cos(freq * t)])

    gain = force / complex(omega**2 - freq**2, 2 * zeta * omega * freq)
    ts = jnp.linspace(0.0, 20.0, 201)
    forced = gain.real * np.cos(freq * np.asarray(ts)) - gain.imag * np.sin(freq * np.asarray(ts))

    def solve(solver):
        return diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, 20.0, None,
                                   jnp.array([gain.real, -gain.imag * freq]), saveat=diffrax.SaveAt(ts=ts),
                                   stepsize_controller=diffrax.PIDController(rtol=1e-4, atol=1e-6), max_steps=200_000)

    ros, tsit = solve(solver(positions=1)), solve(diffrax.Tsit5())
    assert 10 * int(ros.stats["num_steps"]) < int(tsit.stats["num_steps"]), (ros.stats["num_steps"], tsit.stats["num_steps"])
    assert np.max(np.abs(np.asarray(ros.ys[:, 0]) - forced)) < 1e-3 * np.max(np.abs(forced))


def test_small_lu_with_pivoting_solves_what_numpy_solves():
    rng = np.random.default_rng(3)
    for n in (1, 2, 4, 8):
        a = rng.normal(size=(n, n))
        a[0, 0] = 1e-12  # a zero-ish leading pivot needs the row swap
        b = rng.normal(size=n)
        x = np.array([float(v) for v in _lu_solve(_lu([[jnp.asarray(v) for v in row] for row in a]), list(jnp.asarray(b)))])
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)


def _elastic(p):
    return m.set_param(m.set_param(m.set_param(p, "rigid_clamp", 0), "joint_stiffness", 5000.0), "joint_damping", 5.0)


LANES = m.SolverConfig("ros34pw2", rtol=3e-4, atol=3e-6)
"""A setting with a margin to the accuracy on runs other than the benchmark's."""
SETTINGS = {"ros34pw2": LANES, "rodas5p": m.SolverConfig("rodas5p", rtol=3e-4, atol=3e-6)}
"""Each solver at the setting a batch of varied runs needs (benchmarks/RESULTS.md)."""
RUN_S = 20.0


@pytest.fixture(scope="module")
def layouts(prototype):
    """The state's layouts: the prototype's elastic joint of docs/performance.md
    (8 entries: 4 angles, their rates) and the rigid clamp with the winches' lag (8
    entries: 2 angles, their rates and 4 tensions, so that the reduced system holds
    rows that are not rates), each with its reference solve."""
    ts = m.save_times(RUN_S, 10.0)
    out = {}
    for name, p in (("joint", _elastic(prototype)),
                    ("rigid+winch", m.set_param(m.set_param(prototype, "rigid_clamp", 1), "winch_tau", 0.05))):
        out[name] = (p, m.simulate(p, ts, solver=REFERENCE))
    return out


@pytest.mark.parametrize("solver", sorted(SETTINGS))
@pytest.mark.parametrize("layout", ["joint", "rigid+winch"])
def test_model_runs_are_accurate(layouts, layout, solver):
    p, ref = layouts[layout]
    fast = m.simulate(p, ref.t, solver=SETTINGS[solver])
    assert np.degrees(float(jnp.max(jnp.abs(fast.q - ref.q)))) < ACCURACY_DEG
    if layout == "joint":
        # The joint's 10 Hz mode binds Tsit5's step; the Rosenbrock solvers' follow the
        # slow motion (benchmarks/RESULTS.md: about 1,700 against 314 to 543 at rtol 3e-4 in 60 s).
        tsit = m.simulate(p, ref.t, solver=m.SolverConfig("tsit5", rtol=1e-4, atol=1e-6))
        assert 2 * int(fast.num_steps) < int(tsit.num_steps), (fast.num_steps, tsit.num_steps)


def _loss(p, solver, ts):
    def loss(x):
        q = m.simulate(m.set_param(m.set_param(p, "K", x[0]), "joint_stiffness", x[1]), ts, solver=solver, throw=False).q
        return jnp.mean(q**2)

    return loss


FD_REFERENCE = m.SolverConfig("dopri8", rtol=1e-10, atol=1e-12, max_steps=400_000)
"""Central differences with a relative step of 1e-4 carry the solve's error over the
step: 1e-10 / 1e-4 = 1e-6 of the derivative, far inside DERIVATIVE_RTOL."""


GRADIENT_SETTINGS = {"ros34pw2": m.SolverConfig("ros34pw2", rtol=1e-3, atol=1e-5, adjoint="forward"),
                     "rodas5p": m.SolverConfig("rodas5p", rtol=1e-3, atol=1e-5, adjoint="forward")}
"""Each solver at rtol 1e-3, the loosest setting of the work-precision table whose
six-parameter gradient is accurate with W differentiated (benchmarks/RESULTS.md)."""


@pytest.fixture(scope="module")
def central_differences(layouts):
    p = layouts["joint"][0]
    ts = m.save_times(10.0, 10.0)
    x0 = jnp.array([float(p.taglines.K), 5000.0])
    ref_loss = jax.jit(_loss(p, FD_REFERENCE, ts))
    step = 1e-4 * x0
    fd = np.array([(ref_loss(x0.at[i].add(step[i])) - ref_loss(x0.at[i].add(-step[i]))) / (2 * step[i]) for i in range(2)])
    return p, ts, x0, fd


@pytest.mark.parametrize("solver", sorted(GRADIENT_SETTINGS))
def test_derivatives_match_central_differences_of_the_reference(central_differences, solver):
    """Forward mode on the model (what identification and the tuner use), in K and the
    joint's stiffness, the parameter its stiff mode moves with."""
    p, ts, x0, fd = central_differences
    fwd = jax.jacfwd(_loss(p, GRADIENT_SETTINGS[solver], ts))(x0)
    assert np.linalg.norm(np.asarray(fwd) - fd) < DERIVATIVE_RTOL * np.linalg.norm(fd), (fwd, fd)


@pytest.mark.parametrize("solver", [Ros34PW2, Rodas5P])
def test_reverse_mode_equals_forward_mode_and_the_exact_derivative(solver):
    """Reverse mode through the solver (diffrax's checkpointed adjoint over its steps,
    W differentiated in both modes) on the forced oscillator, whose response's
    derivative in the forcing amplitude is the response at unit amplitude: the two
    modes differentiate one discrete solve, so they agree to round-off, and both match
    the exact derivative within the solve's tolerance."""
    ts = jnp.linspace(0.0, 10.0, 51)
    _, exact = _oscillator(omega=3.0, zeta=0.05, force=1.0, freq=1.3)

    def q(force, adjoint):
        field = lambda t, y, a: jnp.stack([y[1], -9.0 * y[0] - 0.3 * y[1] + a * jnp.cos(1.3 * t)])  # noqa: E731
        sol = diffrax.diffeqsolve(diffrax.ODETerm(field), solver(positions=1), 0.0, 10.0, None, jnp.zeros(2),
                                  args=force, saveat=diffrax.SaveAt(ts=ts), adjoint=adjoint,
                                  stepsize_controller=diffrax.PIDController(rtol=1e-7, atol=1e-9), max_steps=10_000)
        return sol.ys[:, 0]

    rev = jax.jacrev(lambda f: q(f, diffrax.RecursiveCheckpointAdjoint()))(2.0)
    fwd = jax.jacfwd(lambda f: q(f, diffrax.ForwardMode()))(2.0)
    np.testing.assert_allclose(rev, fwd, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fwd, exact(np.asarray(ts)), atol=1e-5 * np.max(np.abs(exact(np.asarray(ts)))))


@pytest.fixture(scope="module")
def lanes(layouts):
    """Two lanes of the joint at half and twice the tension law's K, with their
    reference solves."""
    p, ref = layouts["joint"]
    batch = jax.vmap(lambda k: m.set_param(p, "K", k))(jnp.array([0.5, 2.0]) * float(p.taglines.K))
    return batch, _lanes(batch, ref.t, REFERENCE), ref.t


def _lanes(batch, ts, solver):
    return jax.vmap(lambda q: m.simulate(q, ts, solver=solver, throw=False).q)(batch)


@pytest.mark.parametrize("solver", sorted(SETTINGS))
def test_a_batch_agrees_with_the_reference_lane_by_lane(lanes, solver):
    """Ros34PW2's lanes share the Jacobian's refreshes (`model.rosenbrock`'s docstring), so
    a lane need not equal its run alone to round-off: each is within the accuracy of
    its own reference solve; so are Rodas5P's, whose Jacobian is every lane's own."""
    batch, reference, ts = lanes
    fast = _lanes(batch, ts, SETTINGS[solver])
    assert np.degrees(float(jnp.max(jnp.abs(fast - reference)))) < ACCURACY_DEG


def test_bad_solver_fields_are_refused():
    with pytest.raises(ValueError, match="positions and jacobian_every"):
        Ros34PW2(positions=0)
    with pytest.raises(ValueError, match="positions"):
        Rodas5P(positions=0)
