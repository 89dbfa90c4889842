"""Simulation API: jit, vmap and a Python loop agree; a mixed batch compiles once;
gradients match finite differences; failures raise."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.model.simulate import BAD_TIMES, FAILED, OK, OUT_OF_RANGE

# Batched arithmetic may round differently (fused, vectorised). While the runs take the
# same steps they agree to round-off. The exact law's kinks (ramp and clip) make the
# adaptive controller sensitive to round-off: if a step accepted in one run is rejected
# in the other (different step counts), the runs agree to the solver's accuracy (rtol
# 1e-6 over a 10 s run) instead.
# The lines' commands follow the angles through the law, K theta + B theta_dot, so their
# tolerance is the angles' carried through it (`_solver_atol`): one machine's rounding
# took 448 against 468 steps in a prototype run at K 3,420 N/rad, with angles 2.7e-5 rad
# and rates 1.8e-4 rad/s apart and commands 0.10 N apart (K 2.7e-5 + B 1.8e-4 = 0.12 N).
ROUND_OFF_ATOL = {"q": 1e-9, "qd": 1e-9, "tip": 1e-9, "tension": 1e-6, "tension_cmd": 1e-6, "operator": 1e-6}
SOLVER_ATOL = {"q": 1e-4, "qd": 1e-3, "tip": 1e-4, "operator": 0.1}


def _solver_atol(p) -> dict:
    """`SOLVER_ATOL` with the lines' tensions' tolerance, N: the angles' and rates'
    carried through the tension law's gains."""
    law = float(p.taglines.K) * SOLVER_ATOL["q"] + float(p.taglines.B) * SOLVER_ATOL["qd"]
    return {**SOLVER_ATOL, "tension": law, "tension_cmd": law}


def _mixed_batch(p):
    """Four runs differing in gains, controls, sea phase and initial state (bent
    starts with the elastic joint; the rigid clamp's follow the cable)."""
    runs = []
    for i, control in enumerate(["none", "mtaps", "hmclm", "mtaps"]):
        q = m.with_control(p, control)
        q = m.set_param(q, "K", float(p.taglines.K) * (1 + 0.3 * i))
        q = m.set_param(q, "Ki", 0.1 * i)
        q = eqx.tree_at(lambda r: r.sea.phase, q, q.sea.phase + 0.2 * i)
        runs.append(q)
    if p.rigid_clamp:
        y0s = jnp.stack([m.initial_sway_deg(theta1=2.0 * i, theta2=2.0 * i, psi1=-1.0 * i, psi2=-1.0 * i)
                         for i in range(4)])
    else:
        y0s = jnp.stack([m.initial_sway_deg(theta1=2.0 * i, psi2=-1.0 * i) for i in range(4)])
    return runs, y0s


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


@pytest.mark.parametrize("smooth, rigid", [(True, False), (False, False), (False, True)])
def test_jit_vmap_and_loop_agree(prototype, smooth, rigid):
    ts = m.save_times(10.0, 10.0)
    runs, y0s = _mixed_batch(dataclasses.replace(prototype, smooth=smooth, rigid_clamp=rigid))
    loop = [m.simulate(r, ts, y0) for r, y0 in zip(runs, y0s)]
    jitted = jax.jit(m.simulate)
    batched = jax.jit(jax.vmap(m.simulate, in_axes=(0, None, 0)))(_stack(runs), ts, y0s)
    for i, ref in enumerate(loop):
        one = jitted(runs[i], ts, y0s[i])
        for other, same_program in ((one, True), (jax.tree_util.tree_map(lambda x: x[i], batched), False)):
            same_steps = int(other.num_steps) == int(ref.num_steps)
            # One program gives one step sequence with the smooth law. The vmapped solve is
            # another: its loop keeps XLA's thunk runtime (each lane saves at its own index,
            # a scatter), while a single run's compiles into one function (`mtaps_jax._xla`),
            # whose field differs by round-off (up to 3e-15 relative, measured), enough to
            # flip a step's acceptance.
            assert same_steps or not (smooth and same_program)
            for field, atol in (ROUND_OFF_ATOL if same_steps else _solver_atol(runs[i])).items():
                np.testing.assert_allclose(getattr(other, field), getattr(ref, field), rtol=0, atol=atol)


SAMPLE_LOOP_RTOL = 1e-12
"""`simulate`'s `sample_loop` changes only how the samples' forces and positions are
evaluated (in a loop, or vectorised), not the solve: the same arithmetic, equal to
rounding (measured 3e-14 N on tensions of 10^2 N)."""


@pytest.mark.parametrize("clamp", ["joint", "rigid", "winch"])
def test_the_sample_loop_gives_the_vectorised_trajectory(prototype, clamp):
    p = m.with_control(prototype, "hmclm")
    p = dataclasses.replace(p, rigid_clamp=clamp == "rigid", winch_lag=clamp == "winch")
    y0 = m.initial_sway_deg(theta1=3.0, psi1=-2.0) if clamp == "rigid" else m.initial_sway_deg(theta1=3.0, psi2=-2.0)
    ts = m.save_times(10.0, 50.0)
    run = jax.jit(m.simulate, static_argnames=("sample_loop",))
    a, b = run(p, ts, y0, sample_loop=True), run(p, ts, y0, sample_loop=False)
    assert int(a.num_steps) == int(b.num_steps)
    for field in ("q", "qd", "tension_cmd", "tension", "operator_cmd", "operator", "aspd", "tip", "ship",
                  "cable_tension"):
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        scale = max(1.0, float(np.max(np.abs(y))))
        np.testing.assert_allclose(x, y, rtol=0, atol=SAMPLE_LOOP_RTOL * scale, err_msg=field)


def test_mixed_batch_compiles_once(prototype):
    ts = m.save_times(5.0, 10.0)
    traces = []

    def amplitude(p, y0):
        traces.append(1)  # runs once per trace, not per call
        return m.simulate(p, ts, y0).q.std(0)

    f = jax.jit(jax.vmap(amplitude))
    runs, y0s = _mixed_batch(prototype)
    a = f(_stack(runs), y0s)
    runs2 = [m.set_param(r, "B", 2 * float(r.taglines.B)) for r in reversed(runs)]
    b = f(_stack(runs2), y0s[::-1])
    assert len(traces) == 1
    assert not np.allclose(a, b)


FIELD_TRACES = 1
"""Traces of the vector field's body in one traced solve, its derivatives' included
(`Trajectory`'s per-sample evaluation of the forces is `model.simulate`'s own call, not
counted). The inlined field was traced three times, in every mode (measured): the
first step size's guess, the first evaluation and the loop's step."""


@pytest.mark.parametrize("mode", ["forward", "jacfwd", "grad"])
def test_a_solve_traces_the_vector_field_once(prototype, monkeypatch, mode):
    """The jitted field serves every call in the solve, and its JVP and transpose,
    from one trace (docs/performance.md, "Tracing: the vector field once")."""
    from mtaps_jax.model import dynamics as _dynamics

    calls = []
    body = _dynamics.evaluate

    def counted(*args):
        calls.append(1)  # runs at trace time only
        return body(*args)

    monkeypatch.setattr(_dynamics, "evaluate", counted)
    jax.clear_caches()  # JAX's trace cache is global: another test's trace of the field would hide this one's
    ts = m.save_times(2.0, 10.0)
    forward = m.SolverConfig(adjoint="forward")

    def swing(k, solver=m.SolverConfig()):
        return m.simulate(m.set_param(prototype, "K", k), ts, solver=solver, throw=False).q

    fn = {"forward": swing, "jacfwd": jax.jacfwd(lambda k: swing(k, forward)),
          "grad": jax.grad(lambda k: jnp.sum(swing(k) ** 2))}[mode]
    jax.jit(fn).trace(jnp.asarray(float(prototype.taglines.K)))
    assert len(calls) == FIELD_TRACES, len(calls)


GRAD_RTOL = 2e-4  # central differences on an adaptive solve at rtol 1e-10, step 1e-4 relative
GRAD_NAMES = ("L1", "cable_damping", "joint_damping", "joint_stiffness", "K", "B", "Ki", "Ko")


@pytest.mark.slow
def test_gradients_match_finite_differences():
    p = m.preset("full-scale", "ss3", "hmclm")
    p = dataclasses.replace(p, smooth=True, rigid_clamp=False)  # the joint's gradients too
    ts = m.save_times(8.0, 10.0)
    y0 = m.initial_sway_deg(theta1=4.0, psi1=2.0, theta2=5.0, psi2=3.0)
    solver = m.SolverConfig(rtol=1e-10, atol=1e-12)
    x0 = jnp.array([float(m.PARAMETERS[n].get(p)) for n in GRAD_NAMES])

    def loss(x):
        q = p
        for i, n in enumerate(GRAD_NAMES):
            q = m.set_param(q, n, x[i], edge_units=False)
        tr = m.simulate(q, ts, y0, solver=solver)
        return jnp.mean(tr.q**2)

    g = jax.jit(jax.grad(loss))(x0)
    f = jax.jit(loss)
    for i, n in enumerate(GRAD_NAMES):
        h = 1e-4 * abs(float(x0[i]))
        fd = (f(x0.at[i].add(h)) - f(x0.at[i].add(-h))) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=GRAD_RTOL), n


def test_solver_failure_raises(prototype):
    ts = m.save_times(5.0)
    with pytest.raises(Exception, match="ODE solve failed"):
        jax.block_until_ready(m.simulate(prototype, ts, solver=m.SolverConfig(max_steps=5)))
    with pytest.raises(Exception, match="ODE solve failed"):  # NaN met inside jit
        jax.block_until_ready(jax.jit(m.simulate)(prototype, ts, jnp.full(8, jnp.nan)))


def test_a_failed_run_s_status_names_why_and_check_status_raises_for_it(prototype):
    """Without `throw`, a failure is data: NaN states and `Trajectory.status`, which
    `check_status` turns into the error `throw` raises (on the host, no callback)."""
    ts = m.save_times(5.0)
    short = m.simulate(prototype, ts, solver=m.SolverConfig(max_steps=5), throw=False)
    assert int(short.status) == FAILED and np.all(np.isnan(np.asarray(short.q)))
    with pytest.raises(m.SolveError, match="ODE solve failed"):
        m.check_status(short.status)
    ok = m.simulate(prototype, ts, throw=False)
    assert int(ok.status) == OK
    m.check_status(ok.status)  # no error
    bad = m.set_param(prototype, "m2", -10.0)
    batch = _stack([prototype, bad, prototype])
    runs = jax.jit(jax.vmap(lambda p: m.simulate(p, ts, throw=False).status))(batch)
    assert np.asarray(runs).tolist() == [OK, OUT_OF_RANGE, OK]
    with pytest.raises(m.SolveError, match=r"1 of 3 runs: a parameter is out of its range"):
        m.check_status(runs)
    backwards = jax.jit(lambda p, t: m.simulate(p, t, throw=False).status)(prototype, ts[::-1])
    assert int(backwards) == BAD_TIMES  # a traced grid is checked in the program
    # diffrax's own check of its save times is never met: a decreasing grid is solved
    # on its sorted times, one with a repeated time on its own (diffrax takes it).
    repeated = jax.jit(lambda p, t: m.simulate(p, t, throw=False))(prototype, ts.at[3].set(ts[2]))
    assert int(repeated.status) == BAD_TIMES and np.all(np.isfinite(np.asarray(repeated.q)))
    with pytest.raises(Exception, match="save times ts must be strictly increasing"):
        jax.block_until_ready(jax.jit(lambda p, t: m.simulate(p, t).q)(prototype, ts[::-1]))


_NO_CALLBACK_SCRIPT = """
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import mtaps_jax as m
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.commands import error_checks_as_nan
from mtaps_jax.commands.simulate import _batch_simulate
from mtaps_jax.identification.assessment import _validity_jit
p = m.preset("prototype", "stewart-table2", "mtaps")
ts = m.save_times(2.0)
batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), p, p)
y0, solver = jnp.zeros(8), m.SolverConfig()
merged, (save_idx, metric_idx) = m.merge_times(ts, ts)
with error_checks_as_nan():
    programs = {
        "batch-eval": jax.make_jaxpr(lambda *a: _batch._batched(*a, "map", _batch.batch_mesh()))(batch, ts, y0, solver, 0.1),
        "simulate": jax.make_jaxpr(_batch_simulate())(batch, merged, save_idx, metric_idx, jnp.zeros((2, 8)), solver, 0.1),
        "identify's validity": jax.make_jaxpr(_validity_jit())(p, ts, y0, solver),
        "gradient": jax.make_jaxpr(jax.grad(lambda p: m.simulate(p, ts, throw=False).q.sum()))(p),
    }
    print("with a callback:", [name for name, jaxpr in programs.items() if "callback" in str(jaxpr)])
    print("throw path:", "callback" in str(jax.make_jaxpr(lambda p: m.simulate(p, ts).q)(p)))
"""


def test_the_commands_compiled_programs_hold_no_host_callback():
    """JAX's persistent compilation cache does not store a program with a host
    callback, so the programs the commands compile return their runs' status instead
    of raising from inside (`check_status` after the call), and diffrax's own run-time
    checks of the save times are resolved to NaN while a command runs
    (`commands.error_checks_as_nan`). The traced `throw=True` path keeps its run-time
    check, a callback. In a fresh process: equinox's traces of its checks do not hold
    the mode they were traced in."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _NO_CALLBACK_SCRIPT], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-2:] == ["with a callback: []", "throw path: True"], r.stdout


def test_bad_arguments_fail_before_compiling(prototype):
    ts = m.save_times(1.0)
    with pytest.raises(m.ParameterError, match="y0 must be finite"):
        m.simulate(prototype, ts, jnp.full(8, jnp.nan))
    with pytest.raises(m.ParameterError, match="shape"):
        m.simulate(prototype, ts, jnp.zeros(4))
    with pytest.raises(m.ParameterError, match="unknown solver"):
        m.SolverConfig(solver="euler")
    with pytest.raises(m.ParameterError, match="duration"):
        m.save_times(0.0)
    bad = m.set_param(prototype, "L1", -1.0)
    with pytest.raises(m.ParameterError, match="L1"):
        m.simulate(bad, ts)


def test_trajectory_carries_every_listed_output(prototype):
    ts = m.save_times(2.0, 10.0)
    tr = m.simulate(m.with_control(prototype, "hmclm"), ts)
    n = ts.shape[0]
    shapes = dict(t=(n,), q=(n, 4), qd=(n, 4), tension_cmd=(n, 4), tension=(n, 4),
                  operator_cmd=(n, 2), operator=(n, 2), aspd=(n, 3), tip=(n, 3), ship=(n, 3))
    for k, s in shapes.items():
        assert getattr(tr, k).shape == s, k
    # tip = P1 + l e2, P1 = D + L1 e1: check the geometry at the last sample
    b = prototype.bodies
    e = lambda th, ps: np.array([np.cos(ps) * np.sin(th), -np.sin(ps), -np.cos(ps) * np.cos(th)])  # noqa: E731
    q = np.asarray(tr.q[-1])
    D = np.asarray(m.fixed(prototype).D)
    np.testing.assert_allclose(tr.aspd[-1], D + float(b.L1) * e(q[0], q[1]), atol=1e-12)
    np.testing.assert_allclose(tr.tip[-1], np.asarray(tr.aspd[-1]) + float(b.L2 + b.sbp_length / 2) * e(q[2], q[3]), atol=1e-12)


def test_out_of_range_values_fail_under_jit(prototype):
    """check_params cannot see traced values; the compiled run checks them itself."""
    ts = m.save_times(2.0)
    bad = m.set_param(prototype, "m2", -10.0)
    with pytest.raises(Exception, match="a parameter is out of its range"):
        jax.block_until_ready(jax.jit(m.simulate)(bad, ts))
    batch = _stack([prototype, bad])
    with pytest.raises(m.ParameterError, match=r"m2 = -10 kg is out of range \(batch element 1\)"):
        m.check_params(batch)


def test_tolerances_are_traced(prototype):
    ts = m.save_times(5.0)
    traces = []

    def run(p, solver):
        traces.append(1)
        return m.simulate(p, ts, solver=solver).num_steps

    f = jax.jit(run)
    a = f(prototype, m.SolverConfig(rtol=1e-5))
    b = f(prototype, m.SolverConfig(rtol=1e-9))
    assert len(traces) == 1 and int(b) > int(a)


def test_rigid_clamp_integrates_two_coordinates(prototype):
    p = prototype
    assert p.rigid_clamp and m.preset("full-scale").rigid_clamp  # the presets' default
    assert not m.set_param(p, "rigid_clamp", 0).rigid_clamp
    ts = m.save_times(5.0)
    tr = m.simulate(p, ts, m.initial_sway_deg(theta1=3.0, theta2=3.0))
    np.testing.assert_array_equal(tr.q[:, 2:], tr.q[:, :2])
    with pytest.raises(m.ParameterError, match="rigid_clamp"):
        m.simulate(p, ts, m.initial_sway_deg(theta1=3.0))


def test_save_times_checks():
    with pytest.raises(m.ParameterError, match="finite"):
        m.save_times(float("inf"))
    with pytest.raises(m.ParameterError, match="at least 7"):
        m.save_times(5.0, 0.001)
    with pytest.raises(m.ParameterError, match="strictly increasing"):
        m.simulate(m.preset(), jnp.array([2.0, 1.0, 0.0]))
