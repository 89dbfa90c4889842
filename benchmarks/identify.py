"""Identification benchmark: `mtaps_jax.identify` against SciPy's `least_squares` on
the NumPy model (`numpy_model.py`), fitting the same weighted residual.

The problem: the three synthetic 1:4 prototype records of data/synthetic (no control
and MTAPS under the Table 2 platform motion, and a free swing), five shared physical
parameters (L1, cable_damping, joint_stiffness, K, B) started `START_FACTOR` above
the truth in the records' sidecars, and the swing record's four initial angles,
started from its first sample.

Both sides minimise the same cost, the sum of squared weighted residuals
(model - measured) / sigma over each record's channels (the swing angles, and the
line tensions in the MTAPS record), with sigma from the sidecar's "noise", the
record's smoothed platform motion (`Record.ship_motion`, a natural cubic spline) as
the excitation, the smooth control law, and the same growing-horizon continuation
(`mtaps_jax.identification.identify.HORIZONS_S`, then the full records), each stage integrating
only up to its window, from the last stage's optimum, in the same coordinates (log
of the positive parameters, degrees for the angles). Ours is Levenberg-Marquardt with
forward-mode Jacobians through diffrax (Tsit5); SciPy's is `least_squares` with a
finite-difference Jacobian over `solve_ivp` (`ODE_METHOD`), at the same tolerances.

Before timing, the SciPy residual is checked against ours: the NumPy vector field and
line tensions against `mtaps_jax.vector_field`/`evaluate` at random states, a 20 s
trajectory against `mtaps_jax.simulate`, and the cost at the start point (first
window) and at our optimum (full records) against the costs ours reports there.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

import mtaps_jax as mj
from mtaps_jax.identification.experiments import SWING, TENSIONS
from mtaps_jax.identification.identify import HORIZONS_S
from mtaps_jax.identification.problem import FIT_SOLVER

from . import numpy_model as nm

ROOT = Path(__file__).resolve().parent.parent

DATA = Path(__file__).resolve().parent.parent / "data" / "synthetic"
RECORDS = tuple(DATA / f"{name}.csv" for name in ("proto_none_table2", "proto_mtaps_table2", "proto_swing"))
SWING_RECORD = "proto_swing"
PHYSICAL = ("L1", "cable_damping", "joint_stiffness", "K", "B")
"""Free parameters shared by the three records (fitted on a log scale)."""
INITIAL = tuple(f"{a}_0@{SWING_RECORD}" for a in SWING)
"""The swing record's initial angles (fitted in degrees, from its first sample)."""
FREE = PHYSICAL + INITIAL
START_FACTOR = 1.3
"""The physical parameters start 30 % above the truth."""
QUICK_DURATION_S = 20.0
"""--quick fits each record's first 20 s (both sides)."""
COST_RTOL = 1e-3
"""SciPy's time is the time to a cost within this (relative) of our final cost."""
TIME_CAP_S = 900.0
QUICK_TIME_CAP_S = 300.0
"""SciPy's wall-time cap (s); past it the fit stops and its best cost is reported."""
ODE_METHOD = "RK45"
"""solve_ivp's method: the faster of RK45 and DOP853 at rtol 1e-6 on this model
(benchmarks/RESULTS.md, SciPy baseline); both are explicit Runge-Kutta pairs like
Tsit5."""
LSQ_METHOD = "trf"
"""least_squares' method: the trust-region reflective one (SciPy's default), which,
unlike MINPACK's "lm", rejects a trial point whose solve fails (NaN residuals), as
ours does."""
X_SCALE = "jac"
"""Scale each coordinate by its Jacobian column's norm: Marquardt's diagonal scaling,
as ours."""
FD_REL_STEP = 1e-3
"""least_squares' diff_step: the forward-difference step relative to max(1, |x|) in
the fit's coordinates. The residual carries the solver's error (rtol 1e-6), which
the adaptive step sequence does not vary smoothly, so the default step (1.5e-8)
would amplify it to O(1e2) errors in the Jacobian; sqrt(rtol) balances that error
against the truncation error, as `finite_difference_gradient`'s default does."""
STAGE_FTOL, FINAL_FTOL = 1e-3, 1e-7
"""Relative cost decrease that ends a stage before the last, and the last: ours
(`mtaps_jax.identification.estimate.least_squares`'s stage_ftol and ftol)."""
XTOL = 1e-8
"""Relative step that ends a stage (ours: the same test on the internal step)."""
STAGE_MAX_NFEV = 15
"""Function evaluations (trial points, not counting the Jacobian's) per stage before
the last: ours allows 15 Jacobians per such stage."""
MAX_RHS_CALLS = 6 * FIT_SOLVER.max_steps
"""A solve gives up (NaN residuals: least_squares rejects the trial point) after this
many right-hand sides: ours' step limit (FIT_SOLVER.max_steps Tsit5 steps of six
stages), 13x what a 60 s record takes at the start point. Without it a trial point
with absurd parameters (a stiff joint, a short cable) runs RK45 for hours."""
CAP_CHECK_CALLS = 2000
"""Right-hand sides between checks of the wall-time cap inside a solve."""
PROGRESS_EVERY = 20
"""Residual evaluations between progress lines."""
MODEL_CHECK_S = 20.0
"""Length of the trajectory check against mtaps_jax.simulate (s)."""
TIGHT_RTOL, TIGHT_ATOL = 1e-10, 1e-12
"""Tolerances of the trajectory check's second run (tests/test_baseline.py's): both
solvers' errors fall far below the fit's, so what is left is the models' difference."""
N_CHECK_STATES = 100
"""Random states of the vector-field check, per record."""
CHECK_SCALE_RANGE = (1e-3, 0.3)  # rad, log-uniform sway scales (lines in band and saturated)
CHECK_RATE_FACTOR = 3.0  # 1/s: rates are this times the angles' scale


def truth(path) -> dict:
    """The sidecar's true values of the physical parameters (edge units)."""
    return {k: float(v["value"]) for k, v in mj.read_record(path).metadata["truth"].items()}


def start_values() -> dict:
    """Start of the physical parameters: `START_FACTOR` times the truth."""
    t = truth(RECORDS[0])
    return {k: START_FACTOR * t[k] for k in PHYSICAL}


def _json_horizon(h: float) -> float | str:
    """A horizon for JSON (which has no infinity): the full records are "full"."""
    return h if math.isfinite(h) else "full"


def windows(longest: float) -> list[float]:
    """The continuation's horizons (s), as `mtaps_jax.identify` chooses them, then the
    full records (inf)."""
    return [h for h in HORIZONS_S if h < longest] + [math.inf]


class _TimeCap(Exception):
    """Raised from the residual when the fit's wall-time cap has passed."""


class _StepLimit(Exception):
    """Raised from the right-hand side after MAX_RHS_CALLS calls in one solve."""


class ScipyIdentification:
    """The identification problem on the NumPy model, for `scipy.optimize.least_squares`.

    Records are prepared by `mtaps_jax.experiment` (data, sigma, initial state, the
    rig's parameters and the smoothed platform motion from the sidecar); the model,
    its solve and the optimiser are NumPy/SciPy. Coordinates x: log of each physical
    parameter, degrees for each initial angle. Every residual evaluation is logged
    with its wall time (`history`).
    """

    def __init__(self, duration: float | None = None, rtol: float = 1e-6, atol: float = 1e-8,
                 progress=sys.stdout):
        self.experiments = [mj.experiment(p, duration=duration) for p in RECORDS]
        self.rtol, self.atol, self.progress = rtol, atol, progress
        swing = next(e for e in self.experiments if e.name == SWING_RECORD)
        start = start_values()
        self.x0 = np.array([math.log(start[k]) for k in PHYSICAL]
                           + [math.degrees(swing.y0[SWING.index(n.split("_0@")[0])]) for n in INITIAL])
        self.windows = windows(max(float(e.ts[-1] - e.ts[0]) for e in self.experiments))
        self.history: list[dict] = []
        self._t0 = time.perf_counter()
        self._cap = math.inf
        self._stage = 0

    def values(self, x) -> dict:
        """Edge-unit values of the free parameters at x."""
        return {n: (math.exp(v) if n in PHYSICAL else float(v)) for n, v in zip(FREE, x)}

    def to_x(self, values: dict) -> np.ndarray:
        return np.array([math.log(values[n]) if n in PHYSICAL else values[n] for n in FREE])

    def predict(self, e: mj.Experiment, values: dict, horizon: float) -> np.ndarray | None:
        """Model channels (n_in, c) of record e over its first `horizon` s, SI units;
        None if the solve fails."""
        p = e.params
        for n in PHYSICAL:
            p = mj.set_param(p, n, values[n])
        y0 = np.array(e.y0, dtype=float)
        if e.name == SWING_RECORD:
            for n in INITIAL:
                y0[SWING.index(n.split("_0@")[0])] = math.radians(values[n])
        a = nm.numpy_args(p, smooth_law=True)
        ts = e.ts[e.ts - e.ts[0] <= horizon]
        calls = 0
        deadline = self._t0 + self._cap

        def rhs(t, y, a):  # nm.vector_field, with ours' step limit and the time cap
            nonlocal calls
            calls += 1
            if calls > MAX_RHS_CALLS:
                raise _StepLimit
            if calls % CAP_CHECK_CALLS == 0 and time.perf_counter() > deadline:
                raise _TimeCap
            return nm.vector_field(t, y, a)

        try:
            sol = solve_ivp(rhs, (ts[0], ts[-1]), y0, method=ODE_METHOD, t_eval=ts, rtol=self.rtol,
                            atol=self.atol, args=(a,))
        except (_StepLimit, ArithmeticError, ValueError):  # the limit; math on a diverged state
            return None
        if sol.status != 0 or not np.all(np.isfinite(sol.y)):
            return None
        y = sol.y.T
        tensions = nm.tensions(y, a) if any(c in TENSIONS for c in e.channels) else None
        cols = []
        for c in e.channels:
            if c in SWING:
                cols.append(y[:, SWING.index(c)])
            elif c in TENSIONS:
                cols.append(tensions[:, TENSIONS.index(c)])
            else:
                raise ValueError(f"the SciPy baseline does not model channel {c!r}")
        return np.stack(cols, axis=1)

    def residual(self, x, horizon: float) -> np.ndarray:
        """The weighted residual (model - measured) / sigma over every record's samples
        inside the window (NaN where a solve fails)."""
        if time.perf_counter() - self._t0 > self._cap:
            raise _TimeCap
        values = self.values(x)
        out = []
        for e in self.experiments:
            n = int(np.sum(e.ts - e.ts[0] <= horizon))
            pred = self.predict(e, values, horizon)
            r = np.full((n, len(e.channels)), np.nan) if pred is None else (pred - e.data[:n]) / e.sigma
            out.append(r.ravel())
        r = np.concatenate(out)
        cost = float(r @ r) if np.all(np.isfinite(r)) else math.inf
        self.history.append({"stage": self._stage, "horizon_s": horizon, "cost": cost,
                             "elapsed_s": time.perf_counter() - self._t0, "x": list(map(float, x))})
        if self.progress is not None and len(self.history) % PROGRESS_EVERY == 0:
            best = min(e["cost"] for e in self.history if e["stage"] == self._stage)
            print(f"    scipy: stage {self._stage} ({horizon:g} s), {len(self.history)} evaluations, "
                  f"best cost {best:.6g} ({self.history[-1]['elapsed_s']:.0f} s)", file=self.progress, flush=True)
        return r

    def cost(self, values: dict, horizon: float = math.inf) -> float:
        """The cost at `values` (edge units) over the first `horizon` s, unlogged."""
        saved, self.history = self.history, []
        self._t0, self._cap = time.perf_counter(), math.inf
        r = self.residual(self.to_x(values), horizon)
        self.history = saved
        return float(r @ r)

    def fit(self, time_cap_s: float = TIME_CAP_S) -> dict:
        """The continuation, one least_squares run per window from the last optimum,
        stopped at `time_cap_s` of wall time. Returns the final (or, when capped, the
        best full-record) point, its cost and the log of every evaluation."""
        self.history, self._t0, self._cap = [], time.perf_counter(), time_cap_s
        x, capped, stages = self.x0.copy(), False, []
        for k, h in enumerate(self.windows):
            last = k == len(self.windows) - 1
            self._stage = k
            try:
                res = least_squares(
                    self.residual, x, jac="2-point", method=LSQ_METHOD, x_scale=X_SCALE,
                    diff_step=FD_REL_STEP, ftol=FINAL_FTOL if last else STAGE_FTOL, xtol=XTOL, gtol=None,
                    max_nfev=None if last else STAGE_MAX_NFEV, args=(h,),
                )
            except _TimeCap:
                capped = True
                break
            x = res.x
            stages.append({"horizon_s": _json_horizon(h), "cost": float(2.0 * res.cost), "nfev": int(res.nfev),
                           "njev": int(res.njev), "status": int(res.status), "message": res.message,
                           "elapsed_s": time.perf_counter() - self._t0})
            if self.progress is not None:
                print(f"    scipy: stage {k} ({h:g} s) done, cost {stages[-1]['cost']:.6g}, "
                      f"{res.message} ({stages[-1]['elapsed_s']:.0f} s)", file=self.progress, flush=True)
        elapsed = time.perf_counter() - self._t0
        cost = stages[-1]["cost"] if not capped else None
        if capped:  # the best point evaluated on the full records, if the fit got there
            final = [e for e in self.history if e["stage"] == len(self.windows) - 1 and math.isfinite(e["cost"])]
            if final:
                best = min(final, key=lambda e: e["cost"])
                x, cost = np.array(best["x"]), best["cost"]
        return {"x": x, "values": self.values(x), "capped": capped, "stages": stages, "cost": cost,
                "elapsed_s": elapsed}


# --- checks of the SciPy residual against ours -------------------------------------


def check_model(problem: ScipyIdentification, values: dict, seed: int = 0) -> dict:
    """The NumPy model against mtaps_jax on the records' parameters (smooth law,
    sampled platform motion) at `values`: the vector field and line tensions at random
    states (relative and absolute worst errors), and the angles of a `MODEL_CHECK_S`
    trajectory of each record at the fit's tolerances."""
    rng = np.random.default_rng(seed)
    field = jax.jit(jax.vmap(mj.vector_field, in_axes=(0, 0, None)))
    tension = jax.jit(jax.vmap(lambda t, y, p, fx: mj.evaluate(t, y, p, fx).tension, in_axes=(0, 0, None, None)))
    sim = jax.jit(lambda p, ts, y0, solver: mj.simulate(p, ts, y0, solver=solver, throw=False).q)
    tight = dataclasses.replace(FIT_SOLVER, rtol=TIGHT_RTOL, atol=TIGHT_ATOL)
    vf_err = t_err = 0.0
    traj_err = {"fit tolerances": 0.0, "tight tolerances": 0.0}
    for e in problem.experiments:
        p = e.params
        for n in PHYSICAL:
            p = mj.set_param(p, n, values[n])
        a, fx = nm.numpy_args(p, smooth_law=True), mj.fixed(p)
        ts = rng.uniform(e.ts[0], e.ts[-1], N_CHECK_STATES)
        scale = 10.0 ** rng.uniform(*np.log10(CHECK_SCALE_RANGE), (N_CHECK_STATES, 1))
        ys = np.concatenate([scale * rng.normal(size=(N_CHECK_STATES, 4)),
                             CHECK_RATE_FACTOR * scale * rng.normal(size=(N_CHECK_STATES, 4))], axis=1)
        ours = np.asarray(field(jnp.asarray(ts), jnp.asarray(ys), (p, fx)))
        theirs = np.array([nm.vector_field(t, y, a) for t, y in zip(ts, ys)])
        vf_err = max(vf_err, float(np.max(np.max(np.abs(theirs - ours), axis=1) / np.max(np.abs(ours), axis=1))))
        t_err = max(t_err, float(np.max(np.abs(np.asarray(tension(jnp.asarray(ts), jnp.asarray(ys), p, fx))
                                               - nm.tensions(ys, a)))))
        y0 = np.array(e.y0)
        ts = e.ts[e.ts - e.ts[0] <= MODEL_CHECK_S]
        for label, solver in (("fit tolerances", FIT_SOLVER), ("tight tolerances", tight)):
            q_jax = np.asarray(sim(p, jnp.asarray(ts), jnp.asarray(y0), solver))
            q_np = nm.simulate_scipy(p, ts, y0, method=ODE_METHOD, rtol=float(solver.rtol),
                                     atol=float(solver.atol), args=a).y[:, :4]
            traj_err[label] = max(traj_err[label], float(np.max(np.abs(q_np - q_jax))))
    return {"vector_field_max_rel_error": vf_err, "tension_max_abs_error_N": t_err,
            "trajectory_max_angle_difference_rad": traj_err, "trajectory_s": MODEL_CHECK_S,
            "tight_rtol": TIGHT_RTOL, "tight_atol": TIGHT_ATOL}


def check_costs(problem: ScipyIdentification, ours: dict) -> dict:
    """SciPy's cost against the cost ours reports at the same point: at the start over
    the first window (our first history entry) and at our optimum over the full
    records (our final cost)."""
    hist = ours["optimizer"]["history"]
    start = dict(zip(ours["free"], hist[0]["values"]))
    opt = {n: ours["estimates"][n]["value"] for n in ours["free"]}
    out = {}
    for label, values, horizon, cost in (("start, first window", start, problem.windows[0], hist[0]["cost"]),
                                          ("our optimum, full records", opt, math.inf, ours["cost"])):
        c = problem.cost(values, horizon)
        out[label] = {"horizon_s": _json_horizon(horizon), "ours": cost, "scipy": c, "rel_difference": abs(c - cost) / cost}
    return out


# --- the benchmark --------------------------------------------------------------------


SAME_CONTINUATION = {"horizons": HORIZONS_S, "starts": 1, "start_from_data": False}
"""The settings of ours that SciPy's side reproduces: one start, the given start, the
fixed windows. `identify`'s defaults (the data's start, six starts, windows from the
model) are timed beside them, in a process of their own (`run_defaults`)."""


def run_ours(duration: float | None, settings=SAME_CONTINUATION) -> tuple[list[float], list[dict]]:
    """Two `mtaps_jax.identify` calls in this process: the first compiles, the second
    is warm. Returns both wall times and both results."""
    times, results = [], []
    for _ in range(2):
        t0 = time.perf_counter()
        # the nine parameters of the SciPy side: the initial rates held at the data's (zero)
        fit = mj.identify([str(p) for p in RECORDS], list(FREE), start=start_values(), duration=duration,
                          progress=None, fix_initial_rates=True, **settings)
        times.append(time.perf_counter() - t0)
        results.append(fit.result)
    return times, results


def run_defaults(duration: float | None, env: dict | None = None) -> dict:
    """`identify` on its defaults, first and second call, in a fresh process (so that
    the first call compiles as a user's does): wall times and the final cost. `env`
    is the process's environment (default: this one's)."""
    import subprocess

    code = ("import json, sys; sys.path.insert(0, %r); from benchmarks import identify as b; "
            "t, r = b.run_ours(%r, {}); print(json.dumps({'times': t, 'cost': r[-1]['cost'], "
            "'starts': {k: v for k, v in r[-1]['starts'].items() if k != 'table'}, "
            "'horizons_s': r[-1]['optimizer']['horizons_s']}))") % (str(ROOT), duration)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def first_calls_with_cache(duration: float | None = None) -> dict:
    """`run_defaults` in two fresh processes sharing one persistent compilation
    cache, empty for the first: each process's first and second call (s). The second
    process's first call is what a user's next `mtaps identify` costs."""
    import os
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"}
        for label in ("empty cache", "warm cache"):
            r = run_defaults(duration, env)
            out[label] = {"first_call_s": r["times"][0], "second_call_s": r["times"][1], "cost": r["cost"]}
        out["cache_entries"] = len(os.listdir(cache))
    return out


def _time_to(history, cost, stage) -> float | None:
    """Wall time of the first evaluation in `stage` reaching `cost` (None: never)."""
    return next((e["elapsed_s"] for e in history if e["stage"] == stage and e["cost"] <= cost), None)


def bench_identify(quick: bool) -> dict:
    """Ours (with compile, then warm) against SciPy to within COST_RTOL of our final
    cost, with the checks of the module docstring."""
    duration = QUICK_DURATION_S if quick else None
    cap = QUICK_TIME_CAP_S if quick else TIME_CAP_S
    load_before = os.getloadavg()[0]
    print("  ours, defaults (own process) ...", flush=True)
    defaults = run_defaults(duration)
    print("  ours, SciPy's continuation ...", flush=True)
    (t_compile, t_warm), (first, ours) = run_ours(duration)
    problem = ScipyIdentification(duration)
    print("  checks ...", flush=True)
    start = {**start_values(), **{n: problem.values(problem.x0)[n] for n in INITIAL}}
    model_check = check_model(problem, start)
    cost_check = check_costs(problem, ours)
    print(f"  scipy (cap {cap:.0f} s) ...", flush=True)
    sp = problem.fit(cap)
    last = len(problem.windows) - 1
    target = ours["cost"] * (1.0 + COST_RTOL)
    t_target = _time_to(problem.history, target, last)
    hist_ours = ours["optimizer"]["history"]
    t_ours_target = next((h["elapsed_s"] for h in hist_ours if h["stage"] == last and h["cost"] <= target), None)
    truth_values = truth(RECORDS[0])
    scipy_s = t_target if t_target is not None else cap
    return {
        "quick": quick,
        "date": time.strftime("%Y-%m-%d"),
        # one-minute load averages before and after the section (a shared machine)
        "load_average": [load_before, os.getloadavg()[0]],
        "records": [p.name for p in RECORDS],
        "duration_s": duration,
        "free": list(FREE),
        "start": start,
        "truth": truth_values,
        "horizons_s": [_json_horizon(h) for h in problem.windows],
        "settings": {"ours": f"Levenberg-Marquardt, jacfwd through diffrax, {FIT_SOLVER.solver}",
                     "scipy": f"least_squares(method={LSQ_METHOD!r}, jac='2-point', x_scale={X_SCALE!r}, "
                              f"diff_step={FD_REL_STEP:g}), solve_ivp {ODE_METHOD}",
                     "rtol": problem.rtol, "atol": problem.atol, "cost_rtol": COST_RTOL, "time_cap_s": cap},
        "model_check": model_check,
        "cost_check": cost_check,
        "identify_defaults": {"with_compile_s": defaults["times"][0], "s": defaults["times"][1],
                              "cost": defaults["cost"], "starts": defaults["starts"],
                              "horizons_s": defaults["horizons_s"],
                              "ratio_to_same_continuation": defaults["times"][1] / t_warm,
                              "ratio_to_same_continuation_with_compile": defaults["times"][0] / t_compile},
        "identify_with_compile_s": t_compile,
        "identify_s": t_warm,
        "identify_to_target_s": t_ours_target,
        "identify_cost": ours["cost"],
        "identify_estimates": {n: ours["estimates"][n]["value"] for n in FREE},
        "identify_iterations": len(hist_ours) - 1,  # Levenberg-Marquardt iterations, all stages
        # wall time to the first Jacobian (tracing, compilation and one Jacobian), first and second call
        "identify_first_jacobian_s": [r["optimizer"]["history"][0]["elapsed_s"] for r in (first, ours)],
        "identify_history": [{k: h[k] for k in ("stage", "step", "elapsed_s", "cost")} for h in hist_ours],
        "scipy_identify_s": scipy_s,
        "scipy_reached_target": t_target is not None,
        "scipy_capped": sp["capped"],
        "scipy_total_s": sp["elapsed_s"],
        "scipy_identify_cost": sp["cost"],
        "scipy_identify_estimates": sp["values"],
        "scipy_evaluations": len(problem.history),
        "scipy_stages": sp["stages"],
        # every residual evaluation (trial points and the Jacobian's); cost null: a failed solve
        "scipy_history": [{"stage": e["stage"], "elapsed_s": e["elapsed_s"],
                           "cost": e["cost"] if math.isfinite(e["cost"]) else None} for e in problem.history],
        "identify_speedup_vs_scipy": scipy_s / t_warm,
        "identify_speedup_vs_scipy_with_compile": scipy_s / t_compile,
    }
