"""Linearly implicit Rosenbrock solvers for diffrax, for the model's stiff modes: the
third-order W-method `Ros34PW2` and the fifth-order Rosenbrock method `Rodas5P`.

The elastic ASPD-SBP joint puts a lightly damped relative mode near 10 Hz into the
prototype (docs/model.md), and high tension-law gains stiffen the closed loop; an
explicit solver's step is then bound by stability, not accuracy (1,700 Dopri5 steps
for a 60 s prototype run at any tolerance from 1e-3 to 1e-4). diffrax's implicit
solvers take the slow motion's steps but solve a nonlinear system by Newton's method
at every stage, which costs several times an explicit step on this small system
(docs/performance.md, "A Rosenbrock-W solver"). A Rosenbrock-W method solves one
*linear* system per stage with one matrix per step,

    (I - h gamma W) k_i = h f(t0 + c_i h, y0 + sum_j a_ij k_j) + h W sum_j g_ij k_j,
    y1 = y0 + sum_i b_i k_i,

and keeps its order for *any* matrix W (the W-method order conditions); only its
stability asks W to be close to the Jacobian df/dy on the stiff modes. `Ros34PW2` is
the four-stage, order-3 (embedded order-2), L-stable W-method ROS34PW2 of Rang and
Angermann (2005, BIT Numerical Mathematics 45, "New Rosenbrock W-methods of order 3
for partial differential algebraic equations of index 1").

What makes it cheap here:

- **W is the field's Jacobian, refreshed every `jacobian_every` accepted steps** (one
  forward-mode Jacobian, about five field evaluations on this CPU) and held in the
  solver's state between refreshes: a W-method's order does not depend on W, so a
  lagged W costs nothing in order, only, if it lags far, in stability. In a vmapped
  batch every lane refreshes when any lane is due (one branch instead of a select
  that would compute the Jacobian at every step), so a lane's W, and its result at
  the level of the local error, can differ from its run alone.
- **The time derivative df/dt** (the ship's motion) enters as a Rosenbrock method's
  h^2 gamma_i df/dt term, computed and lagged with W (one more forward-mode
  derivative, in t): the non-autonomous system is the autonomous one in (y, t), whose
  W has df/dt as its column of t.
- **Second-order structure**: the state is (q, v, ...) with dq/dt = v (the model's
  angles and rates, and the winches' tensions after them), so the top rows of W are
  [0, I, 0] and the 8 x 8 (or 12 x 12) system reduces to one of the n - m rows below
  them, (I - h g J_zz - (h g)^2 [J_zq | 0]) z = r_z + h g J_zq r_q with
  q = r_q + h g z[:m] (m = `positions`): a 4 x 4 LU for the model with its joint.
- **Derivatives differentiate W too**: a derivative through a solve is the exact
  derivative of the discrete solution, W's dependence on the state and the
  parameters included (second derivatives of the field, paid only under autodiff;
  the step's time carries none, as diffrax's controller gives it). With W held
  fixed instead (`stop_gradient`), the tangents were a method of lower accuracy
  than the solution: the benchmark's six-parameter gradient was 1.6e-2 off at rtol
  1e-3 against 6.6e-4 with W differentiated, and Rodas5P's, whose order needs the
  exact Jacobian, 2.1e-3 at 1e-4 against 4.0e-7 (docs/performance.md).
- **Dense output** (Ros34PW2) is the cubic Hermite interpolant through (y0, f0) and
  (y1, f1), third order like the method; f1 is the next step's first stage (first
  same as last), so a step costs four field evaluations.

`Rodas5P` (Steinebach 2023) shares the structured W, its LU and the scanned stages,
but is a Rosenbrock method proper: its order 5 needs the exact Jacobian, computed at
every step (lagged by 2 to 8 steps, a 60 s run took 4 to 6 times the steps), at eight field
evaluations a step. It pays where a third-order method needs many steps: the
accuracy a batch of varied runs needs (rtol 3e-4 to 1e-4), and tighter.
"""

from __future__ import annotations

from typing import Any, ClassVar

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np

GAMMA = 4.3586652150845900e-01
"""The method's diagonal coefficient gamma (Rang and Angermann 2005, Table 4.1)."""
_ALPHA = ((), (8.7173304301691801e-01,), (8.4457060015369423e-01, -1.1299064236484185e-01), (0.0, 0.0, 1.0))
_GAMMA_IJ = (
    (),
    (-8.7173304301691801e-01,),
    (-9.0338057013044082e-01, 5.4180672388095326e-02),
    (2.4212380706095346e-01, -1.2232505839045147e00, 5.4526025533510214e-01),
)
_B = (2.4212380706095346e-01, -1.2232505839045147e00, 1.5452602553351020e00, 4.3586652150845900e-01)
_B_EMBEDDED = (3.7810903145819369e-01, -9.6042292212423178e-02, 0.5, 2.1793326075422950e-01)
_C = tuple(sum(row) for row in _ALPHA)  # stage times, fractions of the step
_GAMMA_SUM = tuple(GAMMA + sum(row) for row in _GAMMA_IJ)  # gamma_i, the df/dt term's weights


_STAGES = 4


def _padded(row):
    """A row of coefficients over the stages' k (and the unused last row), zero-padded."""
    return list(row) + [0.0] * (_STAGES + 1 - len(row))


_STAGE_ROWS = tuple(
    np.array(x) for x in zip(*[
        (_padded(_ALPHA[i]), _padded(_GAMMA_IJ[i]), _C[i], _GAMMA_SUM[i]) for i in range(1, _STAGES)
    ] + [(_padded(_B), _padded(()), 1.0, 0.0)])
)
"""Per scanned stage (1 to 3, then y1): its row of alpha_ij, of gamma_ij, its time c_i
and gamma_i; the stages run as one `lax.scan`, so that the field is compiled once for
them (and once more in the Jacobian), not once per stage."""


def _weigh(coefficients, ks):
    """sum_j c_j k_j as a broadcast product and sum (fused by XLA, unlike a dot)."""
    return jnp.sum(coefficients[:, None] * ks, axis=0)


def _lu(a):
    """LU factors of a small matrix given as rows of scalars, with partial pivoting
    written as compare-and-swap selects (elementwise, so XLA fuses it with the rest of
    the step; LAPACK's call costs more than the arithmetic at this size). Returns the
    packed factors and the swaps, for `_lu_solve`."""
    n = len(a)
    a = [list(row) for row in a]
    swaps = []
    for k in range(n):
        for i in range(k + 1, n):  # bubble the largest |a_ik| into row k
            swap = jnp.abs(a[i][k]) > jnp.abs(a[k][k])
            a[k], a[i] = (
                [jnp.where(swap, x, y) for x, y in zip(a[i], a[k])],
                [jnp.where(swap, y, x) for x, y in zip(a[i], a[k])],
            )
            swaps.append((k, i, swap))
        for i in range(k + 1, n):
            a[i][k] = a[i][k] / a[k][k]
            for j in range(k + 1, n):
                a[i][j] = a[i][j] - a[i][k] * a[k][j]
    return a, swaps


def _lu_solve(factors, b):
    """x with A x = b from `_lu`'s factors, b a list of scalars."""
    a, swaps = factors
    n = len(a)
    b = list(b)
    for k, i, swap in swaps:  # the swaps in the order they were made
        b[k], b[i] = jnp.where(swap, b[i], b[k]), jnp.where(swap, b[k], b[i])
    for i in range(n):  # forward substitution, unit lower triangle
        for j in range(i):
            b[i] = b[i] - a[i][j] * b[j]
    x: list[Any] = [None] * n  # filled from the last row up
    for i in reversed(range(n)):
        s = b[i]
        for j in range(i + 1, n):
            s = s - a[i][j] * x[j]
        x[i] = s / a[i][i]
    return x


def _matvec(A, v):
    """A @ v as a broadcast product and sum, which XLA fuses (a dot does not, here)."""
    return jnp.sum(A * v[None, :], axis=1)


class _W(eqx.Module):
    """The matrix W = [[0, I, 0], [J_zq, J_zz]] of a state (q, z) with dq/dt = z[:m],
    J_z = d(dz/dt)/d(q, z), and the solves with I - h gamma W (module docstring)."""

    Jzq: jax.Array  # (n - m, m)
    Jzz: jax.Array  # (n - m, n - m)
    ft: jax.Array  # (n,), df/dt

    @property
    def m(self) -> int:
        return self.Jzq.shape[1]

    def mv(self, v):
        m = self.m
        return jnp.concatenate([v[m : 2 * m], _matvec(self.Jzq, v[:m]) + _matvec(self.Jzz, v[m:])])

    def factor(self, hg):
        m, nz = self.m, self.Jzz.shape[0]
        S = jnp.eye(nz, dtype=self.Jzz.dtype) - hg * self.Jzz
        S = S.at[:, :m].add(-(hg * hg) * self.Jzq)
        return _lu([[S[i, j] for j in range(nz)] for i in range(nz)])

    def solve(self, factors, r, hg):
        m, nz = self.m, self.Jzz.shape[0]
        rz = r[m:] + hg * _matvec(self.Jzq, r[:m])
        z = jnp.stack(_lu_solve(factors, [rz[i] for i in range(nz)]))
        return jnp.concatenate([r[:m] + hg * z[:m], z])


class _Rosenbrock(diffrax.AbstractAdaptiveSolver):
    """What the model's two Rosenbrock solvers share: the state's layout (`positions`),
    the structured W and its Jacobian, which derivatives differentiate too (module
    docstring)."""

    positions: eqx.AbstractVar[int]
    term_structure: ClassVar = diffrax.AbstractTerm

    def _w(self, terms, t, y, args) -> _W:
        t = jax.lax.stop_gradient(t)  # y and args carry their derivatives (module docstring)
        m = self.positions
        J = jax.jacfwd(lambda x: terms.vf(t, x, args)[m:])(y)
        ft = jax.jvp(lambda s: terms.vf(s, y, args), (t,), (jnp.ones_like(t),))[1]
        return _W(J[:, :m], J[:, m:], ft)

    def _check_state(self, y0):
        if y0.ndim != 1 or y0.shape[0] < 2 * self.positions:
            raise ValueError(f"{type(self).__name__} needs a 1-D state of at least {2 * self.positions} entries, "
                             f"got {y0.shape}")

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


class Ros34PW2(_Rosenbrock):
    """ROS34PW2, a third-order L-stable Rosenbrock-W method, for states (q, dq/dt, ...)
    whose first `positions` entries have the next `positions` entries as their time
    derivatives (module docstring). Use with `diffrax.PIDController`.

    **Fields:**
    - `positions`: m, the number of position coordinates at the state's start (4 for
      the model's angles, 2 with the rigid clamp).
    - `jacobian_every`: accepted steps between refreshes of W, the field's Jacobian
      (1: every step, a Rosenbrock method proper).
    """

    positions: int = eqx.field(static=True)
    jacobian_every: int = eqx.field(static=True, default=4)
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation

    def __check_init__(self):
        if self.positions < 1 or self.jacobian_every < 1:
            raise ValueError(f"positions and jacobian_every must be >= 1, got {self.positions}, {self.jacobian_every}")

    def order(self, terms):
        return 3

    def init(self, terms, t0, t1, y0, args):
        self._check_state(y0)
        return terms.vf(t0, y0, args), self._w(terms, t0, y0, args), jnp.zeros((), jnp.int32)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        f0, w, accepted = solver_state
        f0 = jax.lax.cond(  # a jump (never in this project's solves) invalidates the stored f0
            eqxi.unvmap_any(made_jump), lambda: jnp.where(made_jump, terms.vf(t0, y0, args), f0), lambda: f0
        )
        # One branch for all lanes of a vmapped solve (module docstring), not a select
        # that would compute the Jacobian at every step.
        refresh = eqxi.unvmap_any(accepted >= self.jacobian_every)
        w = jax.lax.cond(refresh, lambda: self._w(terms, t0, y0, args), lambda: w)
        accepted = jnp.where(refresh, 1, accepted + 1)  # diffrax keeps the old state on a rejection
        h = t1 - t0
        hg = h * GAMMA
        lu = w.factor(hg)  # the controller's step carries no derivative (diffrax's PIDController)
        dt = y0.dtype
        ks = jnp.zeros((_STAGES + 1, y0.shape[0]), dt).at[0].set(w.solve(lu, h * (f0 + (h * _GAMMA_SUM[0]) * w.ft), hg))

        def stage(ks, row):
            # Stages 1 to 3, then y1 with its field f1 (row 4: b, at t1); its solve is unused.
            alpha, gamma_ij, c, gamma_sum, i = row
            fi = terms.vf(t0 + c * h, y0 + _weigh(alpha, ks), args)
            k = w.solve(lu, h * (fi + w.mv(_weigh(gamma_ij, ks)) + (h * gamma_sum) * w.ft), hg)
            return jax.lax.dynamic_update_index_in_dim(ks, k, i, 0), fi

        rows = (*(jnp.asarray(x, dt) for x in _STAGE_ROWS), jnp.arange(1, _STAGES + 1))
        ks, fs = jax.lax.scan(stage, ks, rows)
        f1 = fs[-1]
        b = jnp.asarray(_padded(_B), dt)
        y1 = y0 + _weigh(b, ks)
        error = _weigh(b - jnp.asarray(_padded(_B_EMBEDDED), dt), ks)
        dense_info = dict(y0=y0, y1=y1, k0=h * f0, k1=h * f1)
        return y1, error, dense_info, (f1, w, accepted), diffrax.RESULTS.successful


# Rodas5P (Steinebach 2023), in the transformed form of Hairer and Wanner's RODAS: the
# stage increments u_i solve (I / (h gamma) - J) u_i = f(t0 + c_i h, y0 + sum_j a_ij u_j)
# + sum_j (C_ij / h) u_j + h d_i df/dt; y1 = y0 + sum_j a_8j u_j + u_8 (stiffly
# accurate: the last stage's argument plus u_8), the embedded solution that argument,
# so that the error estimate is u_8. Coefficients as tabulated by OrdinaryDiffEq.jl
# (`Rodas5PTableau`), rows over the stages, zero-padded.
RODAS5P_GAMMA = 0.21193756319429014
_RODAS_A = np.array([
    [0, 0, 0, 0, 0, 0, 0, 0],
    [3.0, 0, 0, 0, 0, 0, 0, 0],
    [2.849394379747939, 0.45842242204463923, 0, 0, 0, 0, 0, 0],
    [-6.954028509809101, 2.489845061869568, -10.358996098473584, 0, 0, 0, 0, 0],
    [2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641, 0, 0, 0, 0],
    [-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946, 0, 0, 0],
    [-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946, 1, 0, 0],
    [-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946, 1, 1, 0],
])
_RODAS_C = np.array([
    [0, 0, 0, 0, 0, 0, 0, 0],
    [-14.155112264123755, 0, 0, 0, 0, 0, 0, 0],
    [-17.97296035885952, -2.859693295451294, 0, 0, 0, 0, 0, 0],
    [147.12150275711716, -1.41221402718213, 71.68940251302358, 0, 0, 0, 0, 0],
    [165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306, 0, 0, 0, 0],
    [24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125, -0.6610691825249471, 0, 0, 0],
    [30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783, -19.097331116725623,
     -28.087943162872662, 0, 0],
    [37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047, -40.06618937091002,
     -54.66780262877968, -9.48861652309627, 0],
])
_RODAS_TIMES = np.array([0, 0.6358126895828704, 0.4095798393397535, 0.9769306725060716, 0.4288403609558664, 1, 1, 1])
_RODAS_D = np.array([0.21193756319429014, -0.42387512638858027, -0.3384627126235924, 1.8046452872882734,
                     2.325825639765069, 0, 0, 0])
_RODAS_H = np.array([
    [25.948786856663858, -2.5579724845846235, 10.433815404888879, -2.3679251022685204, 0.524948541321073,
     1.1241088310450404, 0.4272876194431874, -0.17202221070155493],
    [-9.91568850695171, -0.9689944594115154, 3.0438037242978453, -24.495224566215796, 20.176138334709044,
     15.98066361424651, -6.789040303419874, -6.710236069923372],
    [11.419903575922262, 2.8879645146136994, 72.92137995996029, 80.12511834622643, -52.072871366152654,
     -59.78993625266729, -0.15582684282751913, 4.883087185713722],
])
"""Dense output: y(s) = (1 - s) y0 + s (y1 + (1 - s) (K1 + s (K2 + s K3))), K = H u."""
_RODAS_Y1 = _RODAS_A[-1] + np.eye(8)[-1]  # y1 = y0 + sum_j (a_8j + [j = 8]) u_j


class _RodasInterpolation(diffrax.AbstractLocalInterpolation):
    """Rodas5P's fourth-order dense output over one step, as a polynomial in the
    step's fraction s: y0 + s (y1 - y0 + K1) + s^2 (K2 - K1) + s^3 (K3 - K2) - s^4 K3."""

    t0: jax.Array
    t1: jax.Array
    coeffs: jax.Array  # (5, n), highest power first

    def __init__(self, *, t0, t1, y0, y1, K):
        self.t0, self.t1 = t0, t1
        self.coeffs = jnp.stack([-K[2], K[2] - K[1], K[1] - K[0], y1 - y0 + K[0], y0])

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        s = jnp.where(self.t0 == self.t1, 0.0, (t0 - self.t0) / jnp.where(self.t0 == self.t1, 1.0, self.t1 - self.t0))
        return jnp.polyval(self.coeffs, s)


class Rodas5P(_Rosenbrock):
    """Rodas5P (Steinebach 2023, "Construction of Rosenbrock-Wanner method Rodas5P and
    numerical benchmarks within the Julia Differential Equations package", BIT
    Numerical Mathematics 63), a fifth-order (embedded fourth-order) L-stable,
    stiffly accurate Rosenbrock method with a fourth-order dense output, for states
    (q, dq/dt, ...) as `Ros34PW2`'s. Eight stages, eight field evaluations and one
    Jacobian (with df/dt) per step: a Rosenbrock method, not a W-method, so the
    Jacobian is exact at every step's start (a lagged one would cost order). It takes
    the steps of a fifth-order method at rtol 3e-4 and tighter, where
    `Ros34PW2`'s third order needs many more (docs/performance.md).

    **Fields:** `positions` as `Ros34PW2`'s.
    """

    positions: int = eqx.field(static=True)
    interpolation_cls: ClassVar = _RodasInterpolation

    def __check_init__(self):
        if self.positions < 1:
            raise ValueError(f"positions must be >= 1, got {self.positions}")

    def order(self, terms):
        return 5

    def init(self, terms, t0, t1, y0, args):
        self._check_state(y0)
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        w = self._w(terms, t0, y0, args)  # fresh at every step: with it lagged (every 2 to 8
        # accepted steps) the 60 s joint run took 880 to 2,280 steps against 225 to 400
        h = t1 - t0
        hg = h * RODAS5P_GAMMA
        lu = w.factor(hg)
        dt = y0.dtype
        f0 = terms.vf(t0, y0, args)
        # (I - h gamma J) u_i = h gamma (f_i + h d_i f_t) + gamma sum_j C_ij u_j
        us = jnp.zeros((8, y0.shape[0]), dt).at[0].set(w.solve(lu, hg * (f0 + (h * _RODAS_D[0]) * w.ft), hg))

        def stage(us, row):
            a, c_ij, c, d, i = row
            fi = terms.vf(t0 + c * h, y0 + _weigh(a, us), args)
            u = w.solve(lu, hg * (fi + (h * d) * w.ft) + RODAS5P_GAMMA * _weigh(c_ij, us), hg)
            return jax.lax.dynamic_update_index_in_dim(us, u, i, 0), None

        rows = tuple(jnp.asarray(x[1:], dt) for x in (_RODAS_A, _RODAS_C, _RODAS_TIMES, _RODAS_D))
        us, _ = jax.lax.scan(stage, us, (*rows, jnp.arange(1, 8)))
        y1 = y0 + _weigh(jnp.asarray(_RODAS_Y1, dt), us)
        K = jnp.sum(jnp.asarray(_RODAS_H, dt)[:, :, None] * us[None], axis=1)
        return y1, us[-1], dict(y0=y0, y1=y1, K=K), None, diffrax.RESULTS.successful
