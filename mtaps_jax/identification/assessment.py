"""A fit assessed: the fit per record and channel, the fitted model's validity on
each record, the prediction of validation records left out of the fit, and the
profile likelihood of a parameter (docs/identification.md, "Fit quality" and
"Profiles")."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from .._errors import FitError, ParameterError
from .._xla import jit
from ..analysis.metrics import metric_rate, metric_times, validity, validity_warnings
from ..model.simulate import check_status, simulate
from .estimate import least_squares
from .problem import _apply_shared, _fitted_run, _predict_jit
from .quality import MAX_RMS_SIGMA, channel_fit


def _fit_quality(experiments, errors):
    """`identification.quality.channel_fit` per record: RMS residual (edge units), sigma and its
    source, RMS / sigma and the normalised fit."""
    return {e.name: channel_fit(e, errors[e.name]) for e in experiments}


@functools.cache
def _validity_jit():
    def one(p, ts, y0, solver):
        traj = simulate(p, ts, y0, solver=solver, throw=False)  # the caller checks the status
        return {**validity(p, traj), "status": traj.status}

    return jit(one)


def _fitted_validity(experiments, values, free, targets, solver) -> tuple[dict, list[str]]:
    """The model's limits of validity (`analysis.metrics.validity`) over each fitted record at
    the estimates, on the metrics' grid: a fit whose model goes slack, swings past
    60 deg or carries a line past its outlet is infeasible, and says so."""
    report, warnings = {}, []
    for e in experiments:
        params, y0 = _fitted_run(e, values, free, targets)
        rate, _ = metric_rate(params)
        span = float(e.ts[-1] - e.ts[0])
        ts = jnp.asarray(np.asarray(metric_times(span, rate)) + float(e.ts[0]))
        v = jax.tree_util.tree_map(np.asarray, _validity_jit()(params, ts, jnp.asarray(y0), solver))
        check_status(v["status"])
        warn = validity_warnings(v, what=f"record {e.name} at the fitted parameters")
        report[e.name] = {
            "valid": bool(v["valid"]),
            "min_cable_tension_N": float(v["min_cable_tension_N"]),
            "min_cable_tension_ratio": float(v["min_cable_tension_ratio"]),
            "max_abs_psi_deg": [float(x) for x in v["max_abs_psi_deg"]],
        }
        warnings += [w + "; the fit is infeasible there" for w in warn]
    return report, warnings


def _validate(experiments, values, free, targets, solver):
    """Predict records left out of the fit with its shared values: per record the
    model's (n, c) values (SI, with biases), the per-channel fit and the warnings."""
    predicted, report, warnings = {}, {}, []
    for e in experiments:
        params, bias = _apply_shared(e, values, free, targets)
        pred = np.asarray(_predict_jit(e.channels, e.frames)(params, jnp.asarray(e.ts), jnp.asarray(e.y0), solver))
        pred = pred + bias
        if not np.all(np.isfinite(pred)):
            raise FitError(f"validation record {e.name}: the model fails to solve with the fitted parameters")
        predicted[e.name] = pred
        report[e.name] = channel_fit(e, pred - e.data)
    for e in experiments:
        high = [f"{e.name}:{c} ({q['rms_sigma']:.2f})" for c, q in report[e.name].items()
                if q["rms_sigma"] > MAX_RMS_SIGMA and q["sigma_source"] == "metadata"]
        if high:
            warnings.append(
                f"the fitted model does not predict validation record {e.name}: RMS residual above "
                f"{MAX_RMS_SIGMA:g} sigma in {', '.join(high)}; likely a model error that the fitted records "
                "absorb into the estimates (check the fixed parameters, free what differs between the records), "
                "or a fit to a local minimum (try more starts, or a start closer to the truth)"
            )
    return predicted, report, warnings


# --- profile likelihood ---

PROFILE_MULTIPLES = (1.0, 2.0, 3.0, 4.5, 7.0, 10.0)
"""Steps of a profile from the estimate, in Gauss-Newton standard errors (internal
coordinate) each way; a side that has not crossed the 95 % level by the last is
unbounded there (within 10 standard errors)."""
PROFILE_STEP_NO_SE = 0.25
"""The profile's unit step (internal coordinate) for a parameter without a
Gauss-Newton standard error."""
PROFILE_ITERATIONS = 20
"""Levenberg-Marquardt iterations of each profile point's refit."""
PROFILE_BELOW = 1e-3
"""A refit below the optimum by more than this share of the 95 % level (in
chi-square) says the fit itself stopped short of the minimum: noted."""


def profile_likelihood(residual, fparams, stage, u_opt, cost_opt, s2, name, se_internal, *, key, coarse,
                       progress=None):
    """The profile of the cost over free parameter `name`: at each value (a ladder
    of `PROFILE_MULTIPLES` standard errors each way from the estimate) the other free
    parameters are fitted again from the neighbouring point's optimum, on the full
    records. The rise of the cost over the optimum, divided by the residual variance
    `s2`, is a chi-square with one degree of freedom; the 95 % interval is where it
    stays below 3.84 (`paper.table2.PROFILE_DELTA_95`), interpolated in its square root
    (linear in the parameter where the profile is quadratic). A side that never
    crosses is unbounded (null), as is a side whose refits fail. `se_internal`: the
    parameter's Gauss-Newton standard error in its internal coordinate (None where it
    has none), the ladder's unit."""
    names = [f.name for f in fparams]
    if name not in names or len(fparams) < 2:
        raise ParameterError(f"profile {name!r}: give a free parameter of a fit with two or more")
    j = names.index(name)
    f = fparams[j]
    others = [g for i, g in enumerate(fparams) if i != j]
    level = float(stats.chi2.ppf(0.95, 1))

    def res_p(values, st):
        full = jnp.concatenate([values[:j], jnp.reshape(st[3], (1,)), values[j:]])
        return residual(full, st[:3])

    h = se_internal if se_internal is not None and se_internal > 0 else PROFILE_STEP_NO_SE
    points = [(0.0, float(f.from_internal(u_opt[j])), 0.0, True, True)]
    bounds, notes = [], []
    for side in (-1.0, 1.0):
        rest = [float(g.from_internal(u_opt[i])) for i, g in enumerate(fparams) if i != j]
        crossed = None
        prev_k, prev_d = 0.0, 0.0
        for k in PROFILE_MULTIPLES:
            uj = u_opt[j] + side * k * h
            value = float(f.from_internal(uj))
            starts = [dataclasses.replace(g, start=v) for g, v in zip(others, rest)]
            st = (stage[0], stage[1], stage[2], jnp.asarray(value))
            try:
                sol = least_squares(res_p, starts, [st], max_steps=PROFILE_ITERATIONS,
                                    cache_key=None if key is None else (key, "profile", j),
                                    coarse=lambda s: (s[0], s[1], coarse, s[3]), progress=None)
                cost = float(sol.r @ sol.r)
                ok, conv = bool(np.all(np.isfinite(sol.r))), bool(sol.converged)
            except FloatingPointError:
                cost, ok, conv = math.nan, False, False
            d = (cost - cost_opt) / s2 if ok else math.nan
            points.append((side * k, value, d, ok, conv))
            if ok and d < -PROFILE_BELOW * level:
                notes.append(f"the refit at {name} = {value:.6g} {f.unit} costs {-d:.3g} (in chi-square) less than "
                             "the fit's optimum: the fit stopped short of the minimum; refit from the profile's point")
            if progress is not None:
                print(f"  profile {name} = {value:.5g} {f.unit}: delta chi-square "
                      + ("failed" if not ok else f"{d:.3g}"), file=progress, flush=True)
            if not ok:
                break
            rest = [float(g.from_internal(x)) for g, x in zip(others, sol.u)]
            if d >= level:
                a, b = math.sqrt(max(prev_d, 0.0)), math.sqrt(d)
                kk = prev_k + (k - prev_k) * (math.sqrt(level) - a) / (b - a) if b > a else k
                crossed = float(f.from_internal(u_opt[j] + side * kk * h))
                if not conv:  # an unconverged refit overstates the rise: the bound would be too tight
                    notes.append(f"the refit at {name} = {value:.6g} {f.unit} did not converge in "
                                 f"{PROFILE_ITERATIONS} iterations; that side's bound is left out")
                    crossed = None
                break
            prev_k, prev_d = k, d
        bounds.append(crossed)
    points.sort()
    return {
        "parameter": name,
        "unit": f.unit,
        "values": [p[1] for p in points],
        "delta_chi2": [None if not math.isfinite(p[2]) else round(p[2], 4) for p in points],
        "refit_ok": [p[3] for p in points],
        "refit_converged": [p[4] for p in points],
        "notes": notes,
        "ci95": bounds,
        "level": round(level, 4),
        "step_internal": h,
        "note": "delta_chi2 = (cost - optimum) / residual variance, the other free parameters refitted; "
                "a null bound is unbounded within the ladder (or a refit failed)",
    }
