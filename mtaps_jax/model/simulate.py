"""Integrate the model with diffrax and return a trajectory pytree."""

from __future__ import annotations

import dataclasses
import math

import diffrax
import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import ParameterError, SolveError, require_x64
from .dynamics import evaluate, fixed, vector_field
from .params import _is_concrete, check_params, range_violation
from .rosenbrock import Rodas5P, Ros34PW2

_SOLVERS = {
    "tsit5": lambda params: diffrax.Tsit5(),
    "dopri5": lambda params: diffrax.Dopri5(),
    "dopri8": lambda params: diffrax.Dopri8(),
    "kvaerno5": lambda params: diffrax.Kvaerno5(),
    # the Rosenbrock-W solver learns where the state's positions end (4 angles, 2 rigid)
    "ros34pw2": lambda params: Ros34PW2(positions=2 if params.rigid_clamp else 4),
    "rodas5p": lambda params: Rodas5P(positions=2 if params.rigid_clamp else 4),
}
"""The diffrax solver of each `SolverConfig.solver`, built for the parameters."""
_ADJOINTS = {
    "recursive": lambda n: diffrax.RecursiveCheckpointAdjoint(checkpoints=n),
    "direct": lambda n: diffrax.DirectAdjoint(),
    "forward": lambda n: diffrax.ForwardMode(),
}


class SolverConfig(eqx.Module):
    """How to integrate: the solver, step limit and adjoint are static (changing one
    recompiles); the tolerances are traced.

    `solver` is one of tsit5 (default), dopri5, dopri8, kvaerno5 (implicit, for a very
    stiff joint) or ros34pw2 (linearly implicit, third order: `model.rosenbrock.Ros34PW2`,
    for the elastic joint's stiff mode and high gains at loose tolerances, rtol 1e-4
    to 1e-3, where it takes a fraction of the explicit solvers' steps;
    docs/performance.md, "A Rosenbrock-W solver") or rodas5p (a fifth-order
    Rosenbrock method, `model.rosenbrock.Rodas5P`, with a fresh Jacobian at every step: the
    fastest solver for the prototype's batches with the elastic joint, at rtol 3e-4,
    accurate on eight checked lanes saved at 10 Hz but 1.1e-3 deg off on sixteen at the
    metrics' 199 Hz, and 5e-3 deg off on a full-scale grid (regular and irregular seas,
    default and high gains; 1.4e-3 deg at rtol 1e-4); docs/performance.md, "batch-eval's
    default"; check it on the batch's own lanes; both Rosenbrock solvers' derivatives
    differentiate their Jacobian, docs/performance.md); `adjoint` is recursive (reverse
    mode, checkpointed), direct or forward (for `jax.jacfwd`). `checkpoints` sets the
    recursive adjoint's number of checkpoints: None (diffrax's default, about log2(max_steps) with recomputation) or
    about the number of steps a run takes, which stores every step and recomputes
    none (benchmarks/RESULTS.md measures both).
    """

    solver: str = eqx.field(static=True, default="tsit5")
    rtol: float = 1e-6  # traced: changing a tolerance does not recompile
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=100_000)
    adjoint: str = eqx.field(static=True, default="recursive")
    checkpoints: int | None = eqx.field(static=True, default=None)
    stop_deg: float | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.solver not in _SOLVERS:
            raise ParameterError(f"unknown solver {self.solver!r}; choose from {sorted(_SOLVERS)}")
        if self.adjoint not in _ADJOINTS:
            raise ParameterError(f"unknown adjoint {self.adjoint!r}; choose from {sorted(_ADJOINTS)}")
        if not self.max_steps >= 1:
            raise ParameterError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.stop_deg is not None and not (0 < self.stop_deg < 180):
            raise ParameterError(f"stop_deg must lie in (0, 180) deg or be None, got {self.stop_deg}")
        if isinstance(self.rtol, jax.core.Tracer) or isinstance(self.atol, jax.core.Tracer):
            return  # traced tolerances, checked when they were built
        if not (np.all(np.asarray(self.rtol) > 0) and np.all(np.asarray(self.atol) > 0)):
            raise ParameterError(f"rtol and atol must be > 0, got {self.rtol}, {self.atol}")


class Trajectory(eqx.Module):
    """A simulated run, sampled at `t` (n samples). Angles in rad, crane frame."""

    t: Float[Array, " n"]  # s
    q: Float[Array, "n 4"]  # rad, (theta1, psi1, theta2, psi2)
    qd: Float[Array, "n 4"]  # rad/s
    tension_cmd: Float[Array, "n 4"]  # N, commanded line tensions (F, N, S, K), before clipping
    tension: Float[Array, "n 4"]  # N, applied line tensions (the winches' output)
    operator_cmd: Float[Array, "n 2"]  # N, commanded operator pulls (in-plane, out-of-plane)
    operator: Float[Array, "n 2"]  # N, applied operator pulls
    aspd: Float[Array, "n 3"]  # m, ASPD (P1) position, crane frame
    tip: Float[Array, "n 3"]  # m, SBP's lower tip, crane frame
    ship: Float[Array, "n 3"]  # roll rad, pitch rad, heave m
    cable_tension: Float[Array, " n"]  # N, hoist cable (positive: taut; a slack cable is outside the model)
    num_steps: Array  # accepted and rejected solver steps
    status: Array  # int, `OK` or why the run failed (`NONFINITE`, `FAILED`, `OUT_OF_RANGE`, `BAD_TIMES`)

    @property
    def y(self):
        return jnp.concatenate([self.q, self.qd], axis=-1)

    def at(self, index) -> "Trajectory":
        """The trajectory at the samples `index` of its time axis (batched or not);
        `num_steps` and `status` are kept."""
        rows = lambda x: jnp.take(x, index, axis=-2)  # noqa: E731  (..., n, k) fields
        return Trajectory(
            t=jnp.take(self.t, index, axis=-1), q=rows(self.q), qd=rows(self.qd),
            tension_cmd=rows(self.tension_cmd), tension=rows(self.tension),
            operator_cmd=rows(self.operator_cmd), operator=rows(self.operator),
            aspd=rows(self.aspd), tip=rows(self.tip), ship=rows(self.ship),
            cable_tension=jnp.take(self.cable_tension, index, axis=-1), num_steps=self.num_steps,
            status=self.status,
        )


def initial_state(theta1=0.0, psi1=0.0, theta2=0.0, psi2=0.0, rates=(0.0, 0.0, 0.0, 0.0)):
    """y0 from angles (rad) and rates (rad/s). The paper's 10 deg initial sway is
    `initial_state(theta1=radians(10), theta2=radians(10))`."""
    return jnp.array([theta1, psi1, theta2, psi2, *rates], dtype=float)


MIN_SAMPLES = 7
"""Fewest save times: the metrics need at least two samples in the last third."""
MAX_SAMPLES = 10_000_000


def as_dtype(tree, dtype):
    """`tree` (parameters, a batch of them, a state) with every floating leaf cast to
    `dtype`, e.g. `jnp.float32` for fast batch evaluation (docs/performance.md)."""
    def cast(x):
        a = jnp.asarray(x)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def save_times(duration: float, rate: float = 10.0):
    """Uniform save times over [0, duration] at `rate` Hz (both ends included)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ParameterError(f"duration must be finite and > 0 s, got {duration}")
    if not (math.isfinite(rate) and rate > 0):
        raise ParameterError(f"save rate must be finite and > 0 Hz, got {rate}")
    n = int(round(duration * rate)) + 1
    if n < MIN_SAMPLES:
        raise ParameterError(
            f"{duration:g} s at {rate:g} Hz gives {n} samples; use at least {MIN_SAMPLES} "
            "(a longer duration or a higher save rate)"
        )
    if n > MAX_SAMPLES:
        raise ParameterError(f"{duration:g} s at {rate:g} Hz gives {n} samples, more than {MAX_SAMPLES}; lower the save rate")
    return jnp.linspace(0.0, duration, n)


_FAILED = (
    "mtaps_jax: the ODE solve failed before the end time (step limit reached, or the "
    "state became non-finite so that every step was rejected). Raise SolverConfig(max_steps=...), loosen rtol/atol, use "
    "solver='kvaerno5' for a very stiff joint (large joint_stiffness), or check the "
    "parameters for a singular configuration (|psi| near 90 deg)."
)
_NONFINITE = (
    "mtaps_jax: the solution contains non-finite values; the state diverged. Check the "
    "gains and parameters, or tighten rtol/atol."
)
_OUT_OF_RANGE = (
    "mtaps_jax: a parameter is out of its range (a mass or length <= 0, a negative gain "
    "or damping, an inverted tension band, or a tagline outlet on the wrong side of the "
    "ASPD); call mtaps_jax.check_params on the concrete parameters to see which."
)

_BAD_TIMES = "mtaps_jax: the save times ts must be strictly increasing (a traced grid that is not)."
OK, NONFINITE, FAILED, OUT_OF_RANGE, BAD_TIMES = 0, 1, 2, 3, 4
"""`Trajectory.status` codes, in the order of precedence that `check_status` reports
(the largest code among a batch's runs names its error)."""
STATUS_MESSAGES = {NONFINITE: _NONFINITE, FAILED: _FAILED, OUT_OF_RANGE: _OUT_OF_RANGE, BAD_TIMES: _BAD_TIMES}


def check_status(status, what: str = "run") -> None:
    """Raise `SolveError` when any entry of a concrete `status` (one run's, or a
    batch's) is not `OK`, with the message of the largest code and how many of the
    runs it failed.

    The compiled programs of this package return their runs' status and call this
    on the host after the call, rather than raising from inside the program through
    a host callback: a program without callbacks is one that JAX's persistent
    compilation cache can store (docs/performance.md, "The compilation cache")."""
    s = np.asarray(status)
    code = int(s.max(initial=OK))
    if code == OK:
        return
    text = STATUS_MESSAGES[code]
    if s.size > 1:  # the count first: the command line keeps a message's first sentence
        text = text.replace("mtaps_jax: ", f"mtaps_jax: {int(np.count_nonzero(s == code))} of {s.size} {what}s: ", 1)
    raise SolveError(text)


def _check_times(params, ts):
    """Concrete checks of the save times against each other and the sea's record."""
    t = np.asarray(ts)
    if not np.all(np.isfinite(t)):
        raise ParameterError("ts must be finite")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("ts must be strictly increasing")
    sea = params.sea
    if hasattr(sea, "span") and not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(sea)):
        first, last = sea.span()
        lo, hi = float(np.max(np.asarray(first))), float(np.min(np.asarray(last)))
        if t[0] < lo - 1e-12 or t[-1] > hi + 1e-12:
            raise ParameterError(
                f"the run [{t[0]:g}, {t[-1]:g}] s leaves the ship-motion record [{lo:g}, {hi:g}] s; "
                "shorten the run or give a longer record"
            )


def rigid_full_state(z):
    """The model's state of the rigid clamp's own (theta, psi, their rates, and the
    winches' tensions when it carries them): the SBP's angles and rates the cable's."""
    return jnp.concatenate([jnp.stack([z[0], z[1], z[0], z[1], z[2], z[3], z[2], z[3]]), z[4:]])


def _rigid_field(t, z, args):
    """The rigid clamp's vector field on its own state (theta, psi, their rates, and
    the winches' tensions when it carries them)."""
    dy = vector_field(t, rigid_full_state(z), args)
    return jnp.concatenate([jnp.stack([dy[0], dy[1], dy[4], dy[5]]), dy[8:]])


def simulate(params, ts, y0=None, *, solver: SolverConfig = SolverConfig(), throw: bool = True,
             sample_loop: bool = False) -> Trajectory:
    """Simulate the system from `y0` (default: at rest) and sample it at times `ts`.

    Pure and traceable: works under `jax.jit`, `jax.vmap` (over parameters, gains,
    controls, sea states and initial states) and `jax.grad`. With concrete arguments it
    checks `params` first (`check_params`), so a bad value fails before compiling.
    A failed or non-finite solve raises an error; it never returns NaNs silently.

    **Arguments:**
    - `params`: `Params`.
    - `ts`: (n,) save times in s, increasing; integration runs from ts[0] to ts[-1].
      Their floating dtype is the state's: float64 by default, float32 if `ts` and
      `params` are float32 (`as_dtype`), for throughput where its accuracy suffices.
      Saving interpolates the solution, so adding save times does not change the
      solver's steps: two grids merged (`merge_times`) give each grid's trajectory
      (`Trajectory.at`) from one solve.
    - `y0`: (8,) initial state (theta1, psi1, theta2, psi2 in rad, then their rates).
    - `solver`: `SolverConfig`.
    - `throw`: with True (default) a failed run raises `SolveError`: on the host
      when `simulate` is called outside a transformation, and at run time through an
      equinox error check (a host callback) when it is traced. With False a failed
      solve returns NaN states and its reason in `Trajectory.status`, for an
      optimiser that rejects such a trial point (identification, tuning) and for
      compiled programs that return the status and call `check_status` after the
      call. diffrax checks its save times with an equinox error check, a host
      callback in equinox's default mode, which keeps a program from JAX's persistent
      compilation cache; `simulate` checks the times itself (`BAD_TIMES`), so a
      program that resolves equinox's checks to NaN (`EQX_ON_ERROR=nan` in its
      environment before equinox is imported; the console scripts while a command
      runs, `commands.error_checks_as_nan`) loses no check and gets programs the
      cache can store (docs/performance.md, "The compilation cache").
    - `sample_loop`: compute the forces, positions and the ship's motion at the
      samples one after another (a `lax.map` over the samples) instead of vectorised
      over them (default). The same numbers (to rounding); on the CPU, inside an
      independent solve (the batch engine's `"map"`), the loop is 1.6x faster on the
      metrics' 199 Hz grid, since XLA's vectorised form of the thousand-operation
      evaluation streams each of its intermediate arrays through memory
      (docs/performance.md, "The metrics at the solve's speed"). Vectorised suits
      vmapped batches and GPUs.
    """
    ts, y0 = _checked(params, ts, y0, "simulate")
    fx = fixed(params)
    bad = jnp.asarray(False)
    if not _is_concrete(params):  # concrete parameters were checked by check_params
        bad = range_violation(params)
        y0 = eqx.error_if(y0, bad, _OUT_OF_RANGE, on_error="raise") if throw else jnp.where(bad, jnp.nan, y0)
    field = _rigid_field if params.rigid_clamp else vector_field
    ys, status, num_steps = _solve(params, ts, diffrax.ODETerm(field), _initial(params, fx, ts, y0), (params, fx),
                                   solver, bad, lambda z: z)
    ys = _raise_on_failure(ys, status, throw)
    return _trajectory(params, fx, ts, ys, num_steps, status, sample_loop)


def simulate_jacfwd(params_of, x, ts, y0=None, *, solver: SolverConfig = SolverConfig(), sample_loop: bool = False,
                    tangent_rtol=None):
    """The run at `params_of(x)` and its derivatives with respect to `x`, from the
    forward sensitivity equations solved beside the state under one error control.

    `jax.jvp` of `simulate` (diffrax's `ForwardMode`) differentiates the solver's
    steps, which the step-size controller chose for the state alone: the tangents'
    own error is never controlled. Where a mode acts on the tangents far more than
    on the state, that error is large. The full-scale tuning runs show it: with the
    0.2 s winches rate-limited (their smooth law's tanh), the angles' tangent in K
    over the first 12 s of the recovery from a 10 deg sway is 11 % off at rtol 1e-6
    (2.3e-2 at 1e-7, 2.2e-3 at 3e-8; 1e-4 with the ideal winch), and the tuner's
    settling term, whose derivative comes from that phase, has the wrong sign in K
    (docs/performance.md, "Derivatives with their error controlled"). Here the
    tangents S_k = dz/dx_k are part of the state, dS_k/dt = df/dz S_k + df/dx_k,
    and the step-size controller holds them to `tangent_rtol` (the state to the
    solver's rtol): the forward sensitivity equations with their own error control,
    as CVODES's forward mode solves them. The vector field's derivatives are one
    `jax.jvp` per direction, vmapped over the directions, its value evaluated once.
    Measured on that run (rtol 1e-6): plain forward mode 1,678 steps, 11 % off;
    here 1,871 steps and 1.9e-2 with `tangent_rtol` 1e-3, 2,375 and 4.1e-3 with
    1e-4, 4,867 and 6.5e-6 with the state's 1e-6. A step costs what a plain
    forward-mode step does (16 to 17 against 17 us on 60 s of that case under
    `configure_cpu`); the solve runs in diffrax's plain `lax` loops (`ForwardMode`'s:
    nothing is differentiated through it), 5 to 13 % faster than the checkpointed
    loops of `RecursiveCheckpointAdjoint`, with the same values
    (docs/performance.md, "Derivatives with their error controlled").

    **Arguments:**
    - `params_of`: x -> `Params` (traceable), e.g. gains set from their logarithms.
    - `x`: (d,) the parameters the derivatives are taken in.
    - `ts`, `y0`, `sample_loop`: as `simulate`'s (`y0` does not depend on x).
    - `solver`: `SolverConfig`; its `adjoint` is not used (nothing is differentiated
      through the solve, which takes `ForwardMode`'s loops whatever it names).
    - `tangent_rtol`: the tangents' relative tolerance (their absolute one scaled
      as the state's, `solver.atol` times tangent_rtol / rtol); None: the state's.

    **Returns:** `(trajectory, tangents)`: the `Trajectory` at `params_of(x)` (its
    status reports a failed solve, whose samples are NaN, as `simulate`'s with
    `throw=False`), and a `Trajectory` of its float fields' derivatives, each with a
    leading axis of d (`num_steps` and `status` are the run's).
    """
    x = jnp.asarray(x)
    if x.ndim != 1:
        raise ParameterError(f"simulate_jacfwd: x must be a 1-D array of parameters, got shape {x.shape}")
    params = params_of(x)
    ts, y0 = _checked(params, ts, y0, "simulate_jacfwd")
    basis = jnp.eye(x.size, dtype=x.dtype)
    both = lambda x: (params_of(x), fixed(params_of(x)))  # noqa: E731
    bad = jnp.asarray(False) if _is_concrete(params) else range_violation(params)
    y0 = jnp.where(bad, jnp.nan, y0)
    field = _rigid_field if params.rigid_clamp else vector_field
    (params, fx), (dparams, dfx) = _jvps(both, (x,), (basis,))  # the model's constants and their derivatives
    z0, s0 = _jvps(lambda p, f: _initial(p, f, ts, y0), (params, fx), (dparams, dfx))

    def sensitivities(t, state, x):
        z, s = state
        return _jvps(lambda z, x: field(t, z, both(x)), (z, x), (s, basis))

    norm = None
    if tangent_rtol is not None:
        weight = solver.rtol / tangent_rtol
        rms = lambda e: jnp.sqrt(jnp.mean(jnp.square(e)))  # noqa: E731
        norm = lambda e: jnp.maximum(rms(e[0]), weight * rms(e[1]))  # noqa: E731
    plain = dataclasses.replace(solver, adjoint="forward")  # lax loops, not checkpointed ones: 5 to 13 % faster
    (zs, ss), status, num_steps = _solve(params, ts, diffrax.ODETerm(sensitivities), (z0, s0), x, plain, bad,
                                         lambda state: state[0], norm)
    traj, tangents = _jvps(lambda p, f, z: _trajectory(p, f, ts, z, num_steps, status, sample_loop),
                           (params, fx, zs), (dparams, dfx, jnp.moveaxis(ss, 1, 0)))
    return traj, eqx.tree_at(lambda tr: (tr.num_steps, tr.status), tangents, (num_steps, status))


def _jvps(f, primals, tangents):
    """`f(*primals)` once and its derivative along each of a batch of tangents (each
    of `tangents` with a leading axis, one row per direction): (value, derivatives
    stacked on that axis)."""
    return jax.vmap(lambda *t: jax.jvp(f, primals, t), out_axes=(None, 0))(*tangents)


def _checked(params, ts, y0, what: str):
    """`simulate`'s checks of its inputs, before any compile: float64, `params`
    (`check_params`), the times (`_check_times`) and `y0` (shape, finite, the rigid
    clamp's). Returns (ts, y0) as arrays of the state's dtype."""
    require_x64(what)
    check_params(params)
    ts = _as_times(ts)
    if params.bodies.m1.dtype != ts.dtype:
        raise ParameterError(
            f"ts is {ts.dtype} but the parameters are {params.bodies.m1.dtype}; cast both with "
            "mtaps_jax.as_dtype (e.g. float32 for fast batches)"
        )
    if not isinstance(ts, jax.core.Tracer):
        _check_times(params, ts)
    if y0 is None:
        y0 = jnp.zeros(8, dtype=ts.dtype)
    y0 = jnp.asarray(y0, dtype=ts.dtype)
    if y0.shape != (8,):
        raise ParameterError(f"y0 must have shape (8,), got {y0.shape}")
    if not isinstance(y0, jax.core.Tracer):
        a = np.asarray(y0)
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"y0 must be finite, got {a.tolist()}")
        if params.rigid_clamp and not (np.allclose(a[2:4], a[0:2]) and np.allclose(a[6:8], a[4:6])):
            raise ParameterError(
                "with rigid_clamp the SBP follows the cable: y0 needs theta2 = theta1, psi2 = psi1 "
                f"and equal rates, got {a.tolist()}"
            )
    return ts, y0


def _initial(params, fx, ts, y0):
    """The solver's initial state from the model's `y0`: the rigid clamp's four
    coordinates or all eight, and the winches' tensions when they lag (starting at
    the law's target: in equilibrium)."""
    z0 = jnp.stack([y0[0], y0[1], y0[4], y0[5]]) if params.rigid_clamp else y0
    if params.winch_lag:
        z0 = jnp.concatenate([z0, evaluate(ts[0], y0, params, fx).tension])
    return z0


def _solve(params, ts, term, z0, args, solver: SolverConfig, bad, primal, norm=None):
    """`term` from `z0` over `ts` under `solver`, with its stop event on the angles of
    the state `primal(z)` (the solver's state, or the model's part of an augmented
    one). Returns (the saved states, NaN where the solve failed; the status, as
    `Trajectory.status`; the number of steps)."""
    event = None
    if solver.stop_deg is not None:
        n_angles = 2 if params.rigid_clamp else 4
        limit = math.radians(solver.stop_deg)
        event = diffrax.Event(lambda t, z, args, **kw: jnp.max(jnp.abs(primal(z)[:n_angles])) > limit)
    grid = ts
    if isinstance(ts, jax.core.Tracer):  # concrete times were checked on the host
        bad_times = jnp.any(ts[1:] <= ts[:-1])
        # A decreasing grid is solved on its sorted times and reported as BAD_TIMES, so
        # that diffrax's own check of its save times (a host callback) never fires.
        grid = jnp.where(jnp.any(ts[1:] < ts[:-1]), jnp.sort(ts), ts)
    sol = diffrax.diffeqsolve(
        term,
        _SOLVERS[solver.solver](params),
        grid[0],
        grid[-1],
        None,
        z0,
        args=args,
        saveat=diffrax.SaveAt(ts=grid),
        stepsize_controller=diffrax.PIDController(rtol=solver.rtol, atol=solver.atol,
                                                  **({} if norm is None else {"norm": norm})),
        max_steps=solver.max_steps,
        adjoint=_ADJOINTS[solver.adjoint](solver.checkpoints),
        event=event,
        throw=False,
    )
    assert sol.ys is not None  # saved at SaveAt(ts=grid)
    ok = sol.result == diffrax.RESULTS.successful
    if event is not None:  # stopped: the samples after the stop are inf (diffrax's fill)
        ok = ok | (sol.result == diffrax.RESULTS.event_occurred)
    finite = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(y)) for y in jax.tree_util.tree_leaves(sol.ys)]))
    status = jnp.where(bad, OUT_OF_RANGE, jnp.where(~ok, FAILED, jnp.where(finite, OK, NONFINITE)))
    if isinstance(ts, jax.core.Tracer):
        status = jnp.where(bad_times, BAD_TIMES, status)
    ys = jax.tree_util.tree_map(lambda y: jnp.where(ok, y, jnp.nan), sol.ys)
    return ys, status, sol.stats["num_steps"]


def _raise_on_failure(ys, status, throw: bool):
    """`ys`, with a failed run raised where `throw`: at run time through an equinox
    error check under a transformation, else on the host (`check_status`)."""
    if throw and isinstance(status, jax.core.Tracer):  # under a transformation: raise at run time
        messages = [STATUS_MESSAGES.get(code, "") for code in range(max(STATUS_MESSAGES) + 1)]  # indexed by code
        ys = eqx.branched_error_if(ys, status != OK, status, messages, on_error="raise")
    elif throw:
        check_status(status)
    return ys


def merge_times(*grids):
    """One grid of save times holding every given grid (concrete, over one interval),
    and for each grid the indices of its times in it: `simulate` on the merged grid,
    then `Trajectory.at(index)`, gives each grid's trajectory from one solve."""
    arrays = [np.asarray(g, dtype=float) for g in grids]
    if not arrays:
        raise ParameterError("merge_times needs at least one grid")
    for g in arrays[1:]:
        if not (np.isclose(g[0], arrays[0][0]) and np.isclose(g[-1], arrays[0][-1])):
            raise ParameterError(
                f"the grids must span one interval, got [{arrays[0][0]:g}, {arrays[0][-1]:g}] and [{g[0]:g}, {g[-1]:g}] s"
            )
    merged = np.unique(np.concatenate(arrays))
    dtype = jnp.asarray(grids[0]).dtype if jnp.issubdtype(jnp.asarray(grids[0]).dtype, jnp.floating) else float
    return jnp.asarray(merged, dtype=dtype), [jnp.asarray(np.searchsorted(merged, g)) for g in arrays]


def _as_times(ts):
    ts = jnp.asarray(ts)
    if not jnp.issubdtype(ts.dtype, jnp.floating):
        ts = ts.astype(float)
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ParameterError(f"ts must be a 1-D array of at least 2 times, got shape {ts.shape}")
    return ts


def _trajectory(params, fx, ts, ys, num_steps, status, sample_loop: bool = False) -> Trajectory:
    """The trajectory pytree from the solver's states on one grid (`simulate`'s
    `sample_loop`: the samples evaluated in a loop, or vectorised)."""
    if params.rigid_clamp:
        ys = jnp.concatenate([ys[:, :2], ys[:, :2], ys[:, 2:4], ys[:, 2:4], ys[:, 4:]], axis=1)
    if sample_loop:
        ev = jax.lax.map(lambda a: evaluate(a[0], a[1], params, fx), (ts, ys))
    else:
        ev = jax.vmap(lambda t, y: evaluate(t, y, params, fx))(ts, ys)
    return Trajectory(
        t=ts,
        q=ys[:, :4],
        qd=ys[:, 4:8],
        tension_cmd=ev.tension_cmd,
        tension=ev.tension,
        operator_cmd=ev.operator_cmd,
        operator=ev.operator,
        aspd=ev.aspd,
        tip=ev.tip,
        ship=ev.ship,
        cable_tension=ev.cable_tension,
        num_steps=num_steps,
        status=status,
    )
