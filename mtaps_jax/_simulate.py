"""Integrate the model with diffrax and return a trajectory pytree."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._dynamics import evaluate, fixed, vector_field
from ._params import ParameterError, check_params

_SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
}
_ADJOINTS = {
    "recursive": lambda: diffrax.RecursiveCheckpointAdjoint(),
    "direct": lambda: diffrax.DirectAdjoint(),
    "forward": lambda: diffrax.ForwardMode(),
}


class SolverConfig(eqx.Module):
    """How to integrate: all fields are static (changing one recompiles).

    `solver` is one of tsit5 (default), dopri5, dopri8 or kvaerno5 (implicit, for a very
    stiff joint); `adjoint` is recursive (reverse mode, checkpointed), direct or forward
    (for `jax.jacfwd`).
    """

    solver: str = eqx.field(static=True, default="tsit5")
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-8)
    max_steps: int = eqx.field(static=True, default=100_000)
    adjoint: str = eqx.field(static=True, default="recursive")

    def __check_init__(self):
        if self.solver not in _SOLVERS:
            raise ParameterError(f"unknown solver {self.solver!r}; choose from {sorted(_SOLVERS)}")
        if self.adjoint not in _ADJOINTS:
            raise ParameterError(f"unknown adjoint {self.adjoint!r}; choose from {sorted(_ADJOINTS)}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ParameterError(f"rtol and atol must be > 0, got {self.rtol}, {self.atol}")
        if not self.max_steps >= 1:
            raise ParameterError(f"max_steps must be >= 1, got {self.max_steps}")


class Trajectory(eqx.Module):
    """A simulated run, sampled at `t` (n samples). Angles in rad, crane frame."""

    t: Float[Array, " n"]  # s
    q: Float[Array, "n 4"]  # rad, (theta1, psi1, theta2, psi2)
    qd: Float[Array, "n 4"]  # rad/s
    tension_cmd: Float[Array, "n 4"]  # N, commanded line tensions (F, N, S, K), before clipping
    tension: Float[Array, "n 4"]  # N, applied line tensions
    operator_cmd: Float[Array, "n 2"]  # N, commanded operator pulls (in-plane, out-of-plane)
    operator: Float[Array, "n 2"]  # N, applied operator pulls
    aspd: Float[Array, "n 3"]  # m, ASPD (P1) position, crane frame
    tip: Float[Array, "n 3"]  # m, SBP's lower tip, crane frame
    ship: Float[Array, "n 3"]  # roll rad, pitch rad, heave m
    num_steps: Array  # accepted and rejected solver steps

    @property
    def y(self):
        return jnp.concatenate([self.q, self.qd], axis=-1)


def initial_state(theta1=0.0, psi1=0.0, theta2=0.0, psi2=0.0, rates=(0.0, 0.0, 0.0, 0.0)):
    """y0 from angles (rad) and rates (rad/s). The paper's 10 deg initial sway is
    `initial_state(theta1=radians(10), theta2=radians(10))`."""
    return jnp.array([theta1, psi1, theta2, psi2, *rates], dtype=float)


def save_times(duration: float, rate: float = 10.0):
    """Uniform save times over [0, duration] at `rate` Hz (both ends included)."""
    if not duration > 0:
        raise ParameterError(f"duration must be > 0 s, got {duration}")
    if not rate > 0:
        raise ParameterError(f"save rate must be > 0 Hz, got {rate}")
    n = int(round(duration * rate)) + 1
    return jnp.linspace(0.0, duration, max(n, 2))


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


def simulate(params, ts, y0=None, *, solver: SolverConfig = SolverConfig()) -> Trajectory:
    """Simulate the system from `y0` (default: at rest) and sample it at times `ts`.

    Pure and traceable: works under `jax.jit`, `jax.vmap` (over parameters, gains,
    controls, sea states and initial states) and `jax.grad`. With concrete arguments it
    checks `params` first (`check_params`), so a bad value fails before compiling.
    A failed or non-finite solve raises an error; it never returns NaNs silently.

    **Arguments:**
    - `params`: `Params`.
    - `ts`: (n,) save times in s, increasing; integration runs from ts[0] to ts[-1].
    - `y0`: (8,) initial state (theta1, psi1, theta2, psi2 in rad, then their rates).
    - `solver`: `SolverConfig`.
    """
    check_params(params)
    ts = jnp.asarray(ts, dtype=float)
    if y0 is None:
        y0 = jnp.zeros(8, dtype=ts.dtype)
    y0 = jnp.asarray(y0, dtype=ts.dtype)
    if y0.shape != (8,):
        raise ParameterError(f"y0 must have shape (8,), got {y0.shape}")
    if not isinstance(y0, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(y0))):
        raise ParameterError(f"y0 must be finite, got {np.asarray(y0).tolist()}")
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ParameterError(f"ts must be a 1-D array of at least 2 times, got shape {ts.shape}")
    if params.rigid_clamp:  # the clamp holds the SBP on the cable's angles
        y0 = y0.at[2:4].set(y0[0:2]).at[6:8].set(y0[4:6])
    fx = fixed(params)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        _SOLVERS[solver.solver](),
        ts[0],
        ts[-1],
        None,
        y0,
        args=(params, fx),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=solver.rtol, atol=solver.atol),
        max_steps=solver.max_steps,
        adjoint=_ADJOINTS[solver.adjoint](),
        throw=False,
    )
    ys = eqx.error_if(sol.ys, sol.result != diffrax.RESULTS.successful, _FAILED)
    ys = eqx.error_if(ys, ~jnp.all(jnp.isfinite(ys)), _NONFINITE)
    ev = jax.vmap(lambda t, y: evaluate(t, y, params, fx))(ts, ys)
    return Trajectory(
        t=ts,
        q=ys[:, :4],
        qd=ys[:, 4:],
        tension_cmd=ev.tension_cmd,
        tension=ev.tension,
        operator_cmd=ev.operator_cmd,
        operator=ev.operator,
        aspd=ev.aspd,
        tip=ev.tip,
        ship=ev.ship,
        num_steps=sol.stats["num_steps"],
    )
