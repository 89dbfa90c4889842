"""The paper's Table 2 as an identification problem: prototype parameters that
reproduce its eight steady-state amplitudes (theta1, psi1, theta2, psi2, without and
with the MTAPS, under theta_1x = 6 sin(pi t / 5), theta_1y = 4 sin(pi t / 6) deg).

Each amplitude is the model's (max - min) / 2 over the last third of a 120 s run
(`amplitude_deg`, as the core study), weighted by `TABLE2_SIGMA_DEG`. Eight numbers
constrain at most eight parameters, and with the rigid clamp of the paper's
Assumption 2 (theta2 = theta1, psi2 = psi1) only four are independent; `uncertainty`
says how well each parameter is constrained, and `stiffness_profile` how stiff the
ASPD-SBP joint must be (docs/identification.md, "Table 2").
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._resources import label, readable, resource
from .._xla import jit
from ..analysis.engine import batch_apply
from ..analysis.metrics import amplitude_deg
from ..identification.estimate import least_squares, uncertainty
from ..identification.problem import model_parameter
from ..model.params import Params, check_params, set_param
from ..model.presets import preset, with_control, with_sea
from ..model.simulate import SolverConfig, save_times, simulate

TABLE2_CSV = resource("paper", "paper_table2_amplitudes.csv")
TABLE2_SIGMA_DEG = 0.1
"""Stated uncertainty of each published amplitude, deg: a steady-state peak read from
an IMU record with ~0.05 deg noise over a beating two-tone response, of which the
paper prints two decimals. Not given by the paper; the standard errors scale with it."""
TABLE2_DURATION_S = 120.0
TABLE2_RATE_HZ = 20.0
"""Save rate of the amplitude runs: the responses' fastest content (the pendulum's
~0.4 Hz mode) is sampled 50 times a period, so a sampled peak is within 0.2 % of
the true one."""
TABLE2_FTOL = 1e-4
"""Stop when a step lowers the cost (~40 at the optimum) by less than 0.01 %: 0.004,
far below the change of 1 that moves a parameter by one standard error. The
amplitudes are max - min over a window, piecewise smooth in the parameters, so the
last digits of the cost come slowly."""
TABLE2_FREE = ("K", "roll_axis_z", "pitch_axis_z")
"""What the table can fix (docs/identification.md): the uncontrolled theta and psi
set the pitch and roll axes' heights, the controlled pair one combination of the
gains (K, with B at its design value; the two move the amplitudes almost alike).
Once the start transient has decayed (cable damping above ~3 N m s/rad) the cable
damping hardly matters, and with it free the fit has an exact null direction."""
TABLE2_CLAMPS = ("rigid", "joint")
TABLE2_SOLVER = SolverConfig(adjoint="forward", max_steps=40_000)
"""Forward mode for the Jacobian; a 120 s pair of runs takes ~1,700 (rigid clamp) to
~6,000 steps (a 1e4 N m/rad joint), and a trial point that needs far more is rejected
(NaN) rather than waited for."""
PROFILE_STIFFNESS = (1e3, 2e3, 3e3, 5e3, 1e4, 3e4)
"""Joint stiffnesses (N m/rad) at which `stiffness_profile` fits again; the rigid clamp
is the stiff end."""
PROFILE_MAX_STEPS = 10
"""Levenberg-Marquardt steps per stiffness: each starts from the last one's optimum."""
PROFILE_DELTA_95 = 3.84
"""Rise of the cost (a chi-square with one degree of freedom) that bounds a profile's
95 % interval."""


def paper_table2(path=TABLE2_CSV) -> dict[str, np.ndarray]:
    """The published amplitudes (deg) as {"none": (4,), "mtaps": (4,)} in the order
    theta1, psi1, theta2, psi2 (the packaged paper/paper_table2_amplitudes.csv)."""
    rows = [line.split(",") for line in readable(path).read_text().splitlines() if line and not line.startswith("#")]
    header, body = rows[0], {r[0].strip(): r for r in rows[1:]}
    col = {h.split("[")[0].strip(): i for i, h in enumerate(header)}
    angles = ("theta1", "psi1", "theta2", "psi2")
    return {
        c: np.array([float(body[a][col[key]]) for a in angles])
        for c, key in (("none", "without_control"), ("mtaps", "with_mtaps"))
    }


def table2_amplitudes(params: Params, *, duration=TABLE2_DURATION_S, rate=TABLE2_RATE_HZ,
                      solver: SolverConfig = TABLE2_SOLVER):
    """(2, 4) amplitudes (deg) of `params` without (row 0) and with the MTAPS (row 1)
    under Table 2's platform programme; NaN where a solve fails. Traceable."""
    p = with_sea(params, "stewart-table2")
    runs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), with_control(p, "none"), with_control(p, "mtaps"))
    ts = save_times(duration, rate)
    q = batch_apply(lambda pp: simulate(pp, ts, solver=solver, throw=False).q, runs)
    return jax.vmap(amplitude_deg)(q)


def _finite(x):
    """JSON-ready floats, None where a solve failed."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(x, dtype=float).ravel()]


def _paper_target():
    """(2, 4) published amplitudes (deg): without and with the MTAPS."""
    paper = paper_table2()
    return jnp.asarray(np.stack([paper["none"], paper["mtaps"]]))


def _with_values(base: Params, names, values) -> Params:
    for name, v in zip(names, values):
        base = set_param(base, name, v)
    return base


def _residual(names, duration):
    """The weighted Table 2 residual of the free parameters `names`, with the data in
    `args` = (target, sigma, base), so that one compiled function serves every base
    (the profile's stiffnesses among them)."""

    def residual(values, args):
        target, sigma, base = args
        amp = table2_amplitudes(_with_values(base, names, values), duration=duration)
        return ((amp - target) / sigma).ravel()

    return residual


def lower_bound(stiffness, delta, level=PROFILE_DELTA_95):
    """`(bound, note)`: the stiffness where the cost's rise `delta` (NaN where a solve
    failed) first falls to `level` and stays below it, by log-linear interpolation;
    None with a note saying why when there is none in the range."""
    k, d = np.asarray(stiffness, dtype=float), np.asarray(delta, dtype=float)
    ok = np.isfinite(d)
    if not ok.all():
        return None, "a solve failed at " + ", ".join(f"{v:g}" for v in k[~ok]) + " N m/rad; no bound"
    inside = d <= level
    if inside.all():
        return None, f"inside the 95 % region already at {k[0]:g} N m/rad: the bound is lower"
    if not inside.any():
        return None, f"outside the 95 % region up to {k[-1]:g} N m/rad: the bound is higher"
    i = int(np.argmax(inside))
    if not inside[i:].all():
        return None, "the profile crosses the 95 % level more than once; no bound"
    lk = np.log(k)
    f = (d[i - 1] - level) / (d[i - 1] - d[i])
    return float(np.exp(lk[i - 1] + f * (lk[i] - lk[i - 1]))), None


def stiffness_profile(base: Params, fparams, values, *, stiffness=PROFILE_STIFFNESS,
                      sigma_deg: float = TABLE2_SIGMA_DEG, duration: float = TABLE2_DURATION_S,
                      rigid_cost: float, max_steps: int = PROFILE_MAX_STEPS, progress=None) -> dict:
    """The profile of the table's cost over the ASPD-SBP joint's stiffness: at each
    `stiffness` (N m/rad, increasing) the elastic joint replaces the rigid clamp and
    the free parameters `fparams` are fitted again, walking from the stiffest (started
    at the clamp's fit `values`) to the softest, each from its neighbour's optimum.
    The rise of the cost over the lowest (normally the clamp's `rigid_cost`) is a
    chi-square with one degree of freedom; the table cannot bound a stiff joint from
    above (the stiffer, the closer to the clamp), so the profile gives a lower bound,
    where the rise crosses `PROFILE_DELTA_95` (log-linear interpolation). A stiffness
    whose solve fails, or whose refit does not converge in `max_steps`, is reported,
    and no bound is given from a profile with a failure."""
    k_all = np.asarray(stiffness, dtype=float)
    if k_all.ndim != 1 or k_all.size < 2 or not np.all(np.diff(k_all) > 0) or not np.all(k_all > 0):
        raise ParameterError("stiffness_profile: give two or more increasing positive stiffnesses")
    target = _paper_target()
    joint = dataclasses.replace(base, rigid_clamp=False)
    names = tuple(f.name for f in fparams)
    key = ("table2-profile", tuple((f.name, f.transform, f.scale) for f in fparams), float(duration), names)
    n = k_all.size
    costs, amps = np.full(n, np.nan), np.full((n, 2, 4), np.nan)
    refit: dict[str, list[float | None]] = {nm: [None] * n for nm in names}
    converged = [False] * n
    start = [dataclasses.replace(f, start=float(v)) for f, v in zip(fparams, values)]
    for i in reversed(range(n)):
        args = (target, jnp.asarray(sigma_deg), set_param(joint, "joint_stiffness", float(k_all[i])))
        try:
            u, _, _, conv, _, _, r, _ = least_squares(
                _residual(names, float(duration)), start, [args], max_steps=max_steps,
                ftol=TABLE2_FTOL, cache_key=key, progress=None,
            )
        except FloatingPointError:
            r = None
        if r is not None and np.all(np.isfinite(r)):
            costs[i] = float(r @ r)
            amps[i] = np.asarray(target) + r.reshape(2, 4) * sigma_deg
            converged[i] = bool(conv)
            fitted = [float(f.from_internal(ui)) for f, ui in zip(start, u)]
            for nm, v in zip(names, fitted):
                refit[nm][i] = v
            start = [dataclasses.replace(f, start=v) for f, v in zip(start, fitted)]
        if progress is not None:
            state = "failed" if not np.isfinite(costs[i]) else f"cost {costs[i]:.4g}" + ("" if converged[i] else
                                                                                        " (not converged)")
            print(f"  joint stiffness {k_all[i]:g} N m/rad: {state}", file=progress, flush=True)
    ok = np.isfinite(costs)
    best = min(float(rigid_cost), float(np.min(costs[ok]))) if ok.any() else float(rigid_cost)
    delta = costs - best
    bound, note = lower_bound(k_all, delta)
    notes = [note] if note else []
    if ok.any() and not all(c for c, good in zip(converged, ok) if good):
        notes.append("the refit did not converge at " + ", ".join(
            f"{k:g}" for k, c, good in zip(k_all, converged, ok) if good and not c) + " N m/rad (its cost is an upper bound)")
    if float(rigid_cost) > best:
        notes.append("a profile point fits better than the rigid clamp's fit; rises are from the lowest cost")
    return {
        "note": "cost = sum of squared misfits in sigma, the free parameters fitted again at each stiffness",
        "joint_stiffness": [float(v) for v in k_all],
        "cost": _finite(costs),
        "delta_cost": _finite(delta),
        "converged": converged,
        "refitted": {nm: [None if v is None else round(v, 6) for v in vs] for nm, vs in refit.items()},
        "rigid_clamp_cost": float(rigid_cost),
        "joint_stiffness_lower_bound_95": None if bound is None else round(bound, 1),
        "bound_note": "; ".join(notes) or None,
        "amplitudes_deg": [[[round(float(v), 4) if np.isfinite(v) else None for v in row] for row in a]
                           for a in amps],
    }


def fit_table2(
    base: Params | None = None,
    free=TABLE2_FREE,
    *,
    clamp: str = "rigid",
    start: dict | None = None,
    sigma_deg: float = TABLE2_SIGMA_DEG,
    duration: float = TABLE2_DURATION_S,
    max_steps: int = 40,
    profile: bool = True,
    progress=sys.stderr,
) -> dict:
    """Fit `free` (names as in `mtaps params`) so that the model's Table 2 amplitudes
    match the paper's. `base`: the prototype preset (smooth law) by default; `clamp`
    "rigid" (the paper's Assumption 2, and the limit the table favours) or "joint"
    (the elastic joint of `base`, whose stiffness may then be free); `clamp` sets
    `base.rigid_clamp`. With the rigid clamp and `profile`, the result also has the
    `stiffness_profile` from the fit.
    Returns JSON-ready data: estimates with standard errors (from the stated sigma),
    the Jacobian's singular values, the fitted against the published amplitudes."""
    t0 = time.perf_counter()
    if clamp not in TABLE2_CLAMPS:
        raise ParameterError(f"unknown clamp {clamp!r}; choose from {', '.join(TABLE2_CLAMPS)}")
    if base is None:
        base = dataclasses.replace(preset("prototype", "stewart-table2", "mtaps"), smooth=True)
    base = dataclasses.replace(check_params(base), rigid_clamp=clamp == "rigid")
    if isinstance(free, str):
        free = [s.strip() for s in free.split(",") if s.strip()]
    free = list(free)
    if not free:
        raise ParameterError("name at least one free parameter (default: " + ",".join(TABLE2_FREE) + ")")
    if len(set(free)) != len(free):
        raise ParameterError(f"free parameters named twice: {', '.join(sorted({f for f in free if free.count(f) > 1}))}")
    if not (isinstance(sigma_deg, (int, float)) and math.isfinite(sigma_deg) and sigma_deg > 0):
        raise ParameterError(f"sigma_deg must be a positive number of degrees, got {sigma_deg!r}")
    if not (isinstance(max_steps, int) and max_steps >= 1):
        raise ParameterError(f"max_steps must be a whole number >= 1, got {max_steps!r}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ParameterError(f"duration must be a positive number of seconds, got {duration!r}")
    start = dict(start or {})
    fparams = []
    for name in free:
        fparams.append(model_parameter(name, start.pop(name, None), base))
    if start:
        raise ParameterError(f"start values for parameters that are not free: {', '.join(start)}")
    if clamp == "rigid" and {"joint_stiffness", "joint_damping"} & {f.name for f in fparams}:
        raise ParameterError("the rigid clamp has no joint to fit; drop joint_stiffness and joint_damping "
                             "from the free parameters, or use clamp 'joint'")
    target = _paper_target()
    names = tuple(f.name for f in fparams)

    if progress is not None:
        print(f"table2: {len(fparams)} free parameters, 8 amplitudes, sigma {sigma_deg:g} deg", file=progress)
    amp0 = np.asarray(jit(lambda p: table2_amplitudes(p, duration=duration))(
        _with_values(base, names, [f.start for f in fparams])))
    if not np.all(np.isfinite(amp0)):
        raise ParameterError("the model fails to solve at the starting parameters")
    u_opt, fn, history, converged, steps, J, r, _ = least_squares(
        _residual(names, float(duration)), fparams, [(target, jnp.asarray(sigma_deg), base)],
        max_steps=max_steps, ftol=TABLE2_FTOL, progress=progress
    )
    report = uncertainty(J, r, u_opt, fparams, fixed_sigma=True)
    if not np.all(np.isfinite(r)):
        raise ParameterError("the model fails to solve at the fitted parameters; start closer")
    values = [report["estimates"][f.name]["value"] for f in fparams]
    fitted = np.asarray(target) + r.reshape(2, 4) * sigma_deg
    angles = ("theta1", "psi1", "theta2", "psi2")

    def table(a):
        return {c: dict(zip(angles, map(float, np.round(a[i], 4)))) for i, c in enumerate(("none", "mtaps"))}

    red = lambda a: dict(zip(angles, map(float, np.round(100 * (1 - a[1] / a[0]), 2))))  # noqa: E731
    # Sensitivity of each amplitude to each parameter (deg per internal unit) tells what the
    # table constrains: a parameter whose column is tiny is set by nothing in the table.
    sens = {f.name: dict(zip([f"{c}.{a}" for c in ("none", "mtaps") for a in angles],
                             map(float, np.round(J[:, i] * sigma_deg, 5)))) for i, f in enumerate(fparams)}
    if not converged:
        report["warnings"].append(f"the optimiser stopped after {steps} steps without converging")
    extra = {}
    if clamp == "rigid" and profile:
        if progress is not None:
            print("table2: joint stiffness profile at the fit", file=progress)
        extra["stiffness_profile"] = stiffness_profile(
            base, fparams, values, sigma_deg=sigma_deg, duration=duration,
            rigid_cost=float(np.sum(r**2)), progress=progress)
    return {
        "schema_version": 2,  # as identify's: residual_variance is cost / dof
        "kind": "mtaps-jax table2 fit",
        "source": f"Sun et al., Table 2 ({label(TABLE2_CSV)})",
        "sigma_deg": sigma_deg,
        "duration_s": duration,
        "clamp": clamp,
        "free": [f.name for f in fparams],
        **report,
        "amplitudes_deg": {"paper": table(np.asarray(target)), "start": table(amp0), "fitted": table(fitted)},
        "reduction_pct": {"paper": red(np.asarray(target)), "fitted": red(fitted)},
        "sensitivity_deg_per_unit": {
            "note": "d amplitude / d internal coordinate (per e-fold of a positive parameter, per `scale` "
                    "of a signed one)",
            **sens,
        },
        "fitted_values": dict(zip([f.name for f in fparams], values)),
        **extra,
        "optimizer": {"method": "Levenberg-Marquardt, jacfwd through diffrax",
                      "converged": converged, "steps": steps, "history": history},
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
