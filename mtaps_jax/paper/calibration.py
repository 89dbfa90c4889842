"""The full-scale gains the paper does not publish, calibrated to its sway bands:
K and B fitted to Figs. 4 and 6's MTAPS bands at B / K fixed (`B_PER_K_S`), then
K_i = K_o to the HMCLM bands (`calibrate`); `--quick` reads a full run's calibration
instead (`read_calibration`). docs/reproduction.md, "Calibration"."""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis.engine import batch_apply
from ..identification.estimate import least_squares, uncertainty
from ..identification.problem import model_parameter
from ..model.params import PARAMETERS
from ..model.presets import preset, with_control
from ..model.simulate import SolverConfig, save_times, simulate
from .inputs import (
    B_PER_K_S,
    BAND_SIGMA_DEG,
    CAL_FTOL,
    CAL_MAX_STEPS,
    CAL_RATE_HZ,
    KI_BOUNDS,
    SEAS,
    _read_json,
    full_scale,
    paper_numbers,
)

# ---------------------------------------------------------------------------------
# Calibration


def _band_residual(names, tie, duration):
    """The weighted band residuals of both seas for free gains `names` (values in edge
    units); `tie` maps a gain to (a free gain, factor) that it follows."""
    solver = SolverConfig(adjoint="forward", max_steps=40_000)
    ts = save_times(duration, CAL_RATE_HZ)

    def residual(values, args):
        batch, target, sigma = args
        given = dict(zip(names, values))
        given.update({name: given[of] * factor for name, (of, factor) in tie.items()})
        for name, v in given.items():
            batch = eqx.tree_at(lambda p: _leaf(p, name), batch, jnp.broadcast_to(v, _leaf(batch, name).shape))
        q = batch_apply(lambda p: simulate(p, ts, solver=solver, throw=False).q, batch)
        steady = q[:, _metrics._window(ts.shape[0]):]
        return (jnp.degrees(jnp.abs(steady).max(axis=(1, 2))) - target) / sigma

    return residual


def _leaf(p, name):
    return PARAMETERS[name].get(p)


def _fit_band(base_gains: dict, control: str, free: str, tie: dict, target: float, *, duration: float,
              bounds=None, progress=None) -> dict:
    """One calibration step: the gain `free` (and those `tie`d to it) so that the
    band under `control` is `target` deg in both seas."""
    runs = [dataclasses.replace(with_control(full_scale(base_gains, sea, "none"), control), smooth=True)
            for sea in SEAS]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    fp = [model_parameter(free, base_gains[free], runs[0])]
    args = (batch, jnp.full(len(SEAS), target), jnp.asarray(BAND_SIGMA_DEG))
    sol = least_squares(_band_residual((free,), tie, float(duration)), fp, [args], max_steps=CAL_MAX_STEPS,
                        ftol=CAL_FTOL, bounds=bounds, progress=progress)
    report = uncertainty(sol.J, sol.r, sol.u, fp, fixed_sigma=True)
    value = report["estimates"][free]["value"]
    gains = {**base_gains, free: value, **{g: value * f for g, (of, f) in tie.items()}}
    band = target + np.asarray(sol.r) * BAND_SIGMA_DEG
    at_bound = bounds is not None and any(math.isclose(value, b, rel_tol=1e-6) for b in bounds[0])
    return {
        "control": control, "free": free, "tied": {g: {"to": of, "factor": f} for g, (of, f) in tie.items()},
        "target_band_deg": target, "sigma_deg": BAND_SIGMA_DEG,
        "band_deg": dict(zip(SEAS, map(float, band))), "cost": float(sol.r @ sol.r),
        "estimate": report["estimates"][free], "gains": gains, "at_bound": bool(at_bound),
        "bounds": None if bounds is None else list(bounds[0]),
        "converged": bool(sol.converged), "steps": int(sol.steps), "warnings": report["warnings"],
        "rule": "the largest |angle| of theta1, psi1, theta2, psi2 over the last third of the run",
    }


def kb_check(gains: dict, duration: float) -> dict:
    """The MTAPS band's Jacobian in (log K, log B) at `gains`, both seas: its singular
    values, and the ratio of B's effect to K's in each sea (1 when they move the band
    alike, so that the band fixes one combination of them)."""
    runs = [dataclasses.replace(with_control(full_scale(gains, sea, "none"), "mtaps"), smooth=True) for sea in SEAS]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    res = _band_residual(("K", "B"), {}, float(duration))
    args = (batch, jnp.zeros(len(SEAS)), jnp.asarray(BAND_SIGMA_DEG))
    J = np.asarray(jit(jax.jacfwd(lambda u: res(jnp.exp(u), args)))(jnp.log(jnp.array([gains["K"], gains["B"]]))))
    s = np.linalg.svd(J, compute_uv=False)
    return {"jacobian_per_efold": J.tolist(), "singular_values": s.tolist(),
            "b_over_k_effect": dict(zip(SEAS, map(float, J[:, 1] / J[:, 0])))}


def calibrate(duration: float, progress=None) -> dict:
    """The two calibration steps (module docstring), from the preset's gains."""
    p = preset("full-scale", "ss3", "hmclm")
    gains = {"K": float(p.taglines.K), "B": float(p.taglines.B), "Ki": float(p.operators.Ki),
             "Ko": float(p.operators.Ko)}
    t0 = time.perf_counter()
    bands = paper_numbers()
    if progress is not None:
        print("reproduce: calibrating K (B = 0.075 s x K) to the MTAPS band", file=progress, flush=True)
    step1 = _fit_band(gains, "mtaps", "K", {"B": ("K", B_PER_K_S)}, bands["band_mtaps"].value, duration=duration,
                      progress=progress)
    if progress is not None:
        print("reproduce: calibrating K_i = K_o to the HMCLM band", file=progress, flush=True)
    step2 = _fit_band(step1["gains"], "hmclm", "Ki", {"Ko": ("Ki", 1.0)}, bands["band_hmclm"].value,
                      duration=duration, bounds=[KI_BOUNDS], progress=progress)
    kb = kb_check(step1["gains"], duration)
    return {"duration_s": duration, "start": gains, "mtaps": step1, "hmclm": step2, "kb_check": kb,
            "gains": step2["gains"], "elapsed_s": round(time.perf_counter() - t0, 1)}


def read_calibration(path) -> dict:
    """The calibration of a reproduction.json (a full run's), checked: its gains K, B,
    Ki and Ko finite and non-negative."""
    doc = _read_json(path, "reproduction.json (--quick reads a full run's calibration)",
                     "`mtaps reproduce --out report`")
    cal = doc.get("calibration")
    if doc.get("kind") != "mtaps-jax reproduction" or not isinstance(cal, dict):
        raise ParameterError(f"{path} is not a reproduction (`mtaps reproduce` writes reproduction.json)")
    gains = cal.get("gains")
    bad = [g for g in ("K", "B", "Ki", "Ko") if not isinstance(gains, dict) or not isinstance(gains.get(g), (int, float))
           or not math.isfinite(gains[g]) or gains[g] < 0]
    if bad:
        raise ParameterError(f"{path}: calibration.gains has no valid {', '.join(bad)}; rerun the full "
                             "`mtaps reproduce`")
    return cal
