"""The paper's Table 2 as an identification problem: prototype parameters that
reproduce its eight steady-state amplitudes (theta1, psi1, theta2, psi2, without and
with the MTAPS, under theta_1x = 6 sin(pi t / 5), theta_1y = 4 sin(pi t / 6) deg).

Each amplitude is the model's (max - min) / 2 over the last third of a 120 s run
(`amplitude_deg`, as the core study), weighted by `TABLE2_SIGMA_DEG`. Eight numbers
constrain at most eight parameters; `uncertainty` says how well each is constrained.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._estimate import least_squares, uncertainty
from ._identify import model_parameter
from ._metrics import amplitude_deg
from ._params import ParameterError, Params, check_params, set_param
from ._simulate import SolverConfig, save_times, simulate

TABLE2_CSV = Path(__file__).resolve().parent.parent / "data" / "paper_table2_amplitudes.csv"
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
TABLE2_FREE = ("joint_stiffness", "joint_damping", "cable_damping", "K", "B", "Lx", "Ly", "Lz")
TABLE2_SOLVER = SolverConfig(adjoint="forward", max_steps=40_000)
"""Forward mode for the Jacobian; a 120 s pair of runs takes ~2,500 steps each, and a
trial point that needs 16x that is rejected (NaN) rather than waited for."""


def paper_table2(path=TABLE2_CSV) -> dict[str, np.ndarray]:
    """The published amplitudes (deg) as {"none": (4,), "mtaps": (4,)} in the order
    theta1, psi1, theta2, psi2 (data/paper_table2_amplitudes.csv)."""
    rows = [line.split(",") for line in Path(path).read_text().splitlines() if line and not line.startswith("#")]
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
    from ._presets import with_control, with_sea

    p = with_sea(params, "stewart-table2")
    runs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), with_control(p, "none"), with_control(p, "mtaps"))
    ts = save_times(duration, rate)
    q = jax.vmap(lambda pp: simulate(pp, ts, solver=solver, throw=False).q)(runs)
    return jax.vmap(amplitude_deg)(q)


def fit_table2(
    base: Params | None = None,
    free=TABLE2_FREE,
    *,
    start: dict | None = None,
    sigma_deg: float = TABLE2_SIGMA_DEG,
    duration: float = TABLE2_DURATION_S,
    max_steps: int = 40,
    progress=sys.stderr,
) -> dict:
    """Fit `free` (names as in `mtaps params`) so that the model's Table 2 amplitudes
    match the paper's. `base`: the prototype preset (smooth law) by default. Returns
    JSON-ready data: estimates with standard errors (from the stated sigma), the
    Jacobian's singular values, the fitted against the published amplitudes."""
    from ._presets import preset

    t0 = time.perf_counter()
    if base is None:
        base = dataclasses.replace(preset("prototype", "stewart-table2", "mtaps"), smooth=True)
    base = check_params(base)
    if isinstance(free, str):
        free = [s.strip() for s in free.split(",") if s.strip()]
    start = dict(start or {})
    fparams = []
    for name in free:
        fparams.append(model_parameter(name, start.pop(name, None), base))
    if start:
        raise ParameterError(f"start values for parameters that are not free: {', '.join(start)}")
    paper = paper_table2()
    target = jnp.asarray(np.stack([paper["none"], paper["mtaps"]]))

    def with_values(values):
        p = base
        for f, v in zip(fparams, values):
            p = set_param(p, f.name, v)
        return p

    def residual(values, args):
        amp = table2_amplitudes(with_values(values), duration=duration)
        return ((amp - args) / sigma_deg).ravel()

    if progress is not None:
        print(f"table2: {len(fparams)} free parameters, 8 amplitudes, sigma {sigma_deg:g} deg", file=progress)
    amp0 = np.asarray(jax.jit(lambda p: table2_amplitudes(p, duration=duration))(base))
    if not np.all(np.isfinite(amp0)):
        raise ParameterError("the model fails to solve at the starting parameters")
    u_opt, fn, history, converged, steps, J, r = least_squares(
        residual, fparams, [target], max_steps=max_steps, ftol=TABLE2_FTOL, progress=progress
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
    return {
        "schema_version": 1,
        "kind": "mtaps-jax table2 fit",
        "source": "Sun et al., Table 2 (data/paper_table2_amplitudes.csv)",
        "sigma_deg": sigma_deg,
        "duration_s": duration,
        "free": [f.name for f in fparams],
        **report,
        "amplitudes_deg": {"paper": table(np.asarray(target)), "start": table(amp0), "fitted": table(fitted)},
        "reduction_pct": {"paper": red(np.asarray(target)), "fitted": red(fitted)},
        "sensitivity_deg_per_unit": {
            "note": "d amplitude / d internal coordinate (log for positive parameters: per e-fold)",
            **sens,
        },
        "fitted_values": dict(zip([f.name for f in fparams], values)),
        "optimizer": {"method": "Levenberg-Marquardt, jacfwd through diffrax",
                      "converged": converged, "steps": steps, "history": history},
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
