"""The paper's results beside the simulator's (`mtaps reproduce`): every number the
paper reports (data/paper_numbers.csv), the scenarios of its Figs. 4 to 9, 11 and 12
and Tables 1 and 2, a calibration of the full-scale gains it does not publish, and
how much each reproduced number moves with the values it does not give.

**Calibration** (the paper publishes no full-scale gains), in two steps that each
leave one unknown, by Levenberg-Marquardt on forward-mode Jacobians through the
solve (`identification.estimate.least_squares`, as `fit_table2`):

1. MTAPS: K, with B tied to it at the preset's ratio B / K = 0.075 s, to the +-1.2 deg
   band of Figs. 4 and 6 in both seas (two residuals). "Stabilises at +-x deg" is
   read literally: the largest |angle| of the four over the last third of the run
   (`band_deg`), which counts a sway's offset from zero as well as its half-range
   (the operators pull from one side, and shift the HMCLM's sway off zero); with the
   rigid clamp theta2 = theta1 and psi2 = psi1, and psi, driven by the roll, is the
   larger in both seas. The report gives the half-range (the amplitude) beside it. The band
   fixes K alone: an e-fold of B moves it about a thousandth as much as an e-fold of
   K (`kb_check` measures the ratio at the result), so B is not the band's to set,
   and the tie keeps the preset's damping time (B sets the initial sway's decay,
   which the report predicts rather than fits).
2. HMCLM: K_i = K_o, with K and B from step 1, to the +-0.5 deg band in both seas,
   the operators' pull capped at the safe force (239 N).

Each residual is (band - paper) / `BAND_SIGMA_DEG`. The calibration runs the smooth
law (`Params.smooth`, as every gradient-based fit here); the reported runs use the
exact law of the presets.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis.batch import spread
from ..identification.estimate import least_squares, uncertainty
from ..identification.identify import model_parameter
from ..model.control import safety
from ..model.params import PARAMETERS, Params, check_params, set_param
from ..model.presets import _preset_values, hands, initial_sway_deg, preset, sea_state, with_control
from ..model.simulate import SolverConfig, check_status, save_times, simulate
from .table2 import paper_table2

ROOT = Path(__file__).resolve().parents[2]
NUMBERS_CSV = ROOT / "data" / "paper_numbers.csv"
TABLE2_FIT = ROOT / "data" / "identified" / "prototype-table2.json"
"""The committed Table 2 identification (`mtaps identify --table2 --out ...`), which
the prototype's runs take their fitted values from."""
COMMITTED_REPORT = ROOT / "report" / "reproduction.json"
"""The committed full run, whose calibration `--quick` reads instead of recomputing."""
TUNED_TABLES = {"full-scale": ROOT / "tuning" / "gains-full-scale.json",
                "prototype": ROOT / "tuning" / "gains-prototype.json"}
KINDS = ("calibrated", "fitted", "prediction")
SEAS = ("ss3", "ss4")
PROTOTYPE_SEAS = ("stewart-fig11", "stewart-table2")
LABEL = {"none": "uncontrolled", "mtaps": "MTAPS", "hmclm": "HMCLM"}
SWAY_DEG = 10.0
"""The paper's initial sway of the SBP (Figs. 8 and 9), deg; with the rigid clamp the
ASPD starts at it too (theta1 = theta2)."""
BAND_SIGMA_DEG = 0.1
"""How well a band is read off the paper's figures, deg: they print +-1.2 and +-0.5,
one decimal. The calibration's standard errors scale with it."""
CAL_RATE_HZ = 20.0
"""Save rate of the calibration's runs: the full scale's fastest content under the
MTAPS (the 0.4 Hz cable mode) 50 samples a period, as `paper.table2.TABLE2_RATE_HZ`."""
B_PER_K_S = 0.075
"""s, B / K of the full-scale preset (4,800 / 64,000), kept by the calibration."""
CAL_FTOL = 1e-4
"""The calibration stops when a step lowers the cost by less than 0.01 %."""
CAL_MAX_STEPS = 15
KI_BOUNDS = (0.01, 10.0)
"""s/rad, K_i = K_o's search range: the parameter's plausible range (`mtaps params`)."""
PAPER_SAFE_FORCE_N = 280.0


@dataclasses.dataclass(frozen=True)
class Number:
    """One number the paper reports (a row of data/paper_numbers.csv)."""

    id: str
    value: float
    unit: str
    kind: str  # one of KINDS
    source: str  # the figure, table or section
    quote: str  # the paper's sentence, or what the value is


REQUIRED = ("band_mtaps", "band_hmclm", "reduction_mtaps", "reduction_hmclm", "improvement", "settling_hmclm",
            "settling_mtaps", "fig11_range",
            *[f"table2_{c}_{a}" for c in ("none", "mtaps", "reduction") for a in _metrics.ANGLES],
            "table2_reduction_mean", "table2_reduction_aspd", "table2_reduction_sbp", "safe_force")
"""The ids the reproduction reads from data/paper_numbers.csv."""


def _read_json(path, what: str, writer: str) -> dict:
    """A JSON file as a dict; missing or malformed is an error naming it and the
    command that writes it."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path} is missing; {writer} writes {what}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ParameterError(f"{path} is not JSON ({err}); {writer} writes {what}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path} is not a JSON object; {writer} writes {what}")
    return doc


def paper_numbers(path=NUMBERS_CSV) -> dict[str, Number]:
    """The paper's reported numbers by id, from `path`; a malformed row, or a missing
    `REQUIRED` id, is an error naming the file (and the line) and what is wrong."""
    path = Path(path)
    lines = [(i + 1, line) for i, line in enumerate(path.read_text().splitlines()) if line and not line.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(line for _, line in lines))))
    header, out = rows[0], {}
    expected = [f.name for f in dataclasses.fields(Number)]
    if header != expected:
        raise ParameterError(f"{path}: header must be {','.join(expected)}, got {','.join(header)}")
    for (lineno, _), row in zip(lines[1:], rows[1:]):
        where = f"{path}:{lineno}"
        if len(row) != len(expected):
            raise ParameterError(f"{where}: {len(row)} fields, expected {len(expected)}")
        rec: dict[str, Any] = dict(zip(expected, row))
        try:
            rec["value"] = float(rec["value"])
        except ValueError:
            raise ParameterError(f"{where}: value {rec['value']!r} is not a number") from None
        if rec["kind"] not in KINDS:
            raise ParameterError(f"{where}: kind {rec['kind']!r}; choose from {', '.join(KINDS)}")
        if rec["id"] in out:
            raise ParameterError(f"{where}: id {rec['id']!r} appears twice")
        out[rec["id"]] = Number(**rec)
    missing = [k for k in REQUIRED if k not in out]
    if missing:
        raise ParameterError(f"{path}: no row for {', '.join(missing)}; the reproduction compares each")
    return out


MIN_DURATION_S = 60.0
"""s, the shortest full run: a steady third of 20 s, longer than the seas' 13 s roll."""
QUICK_MIN_DURATION_S = 20.0


@dataclasses.dataclass(frozen=True)
class Settings:
    """How much a reproduction runs: `duration_s` of every run (the steady state is
    its last third), whether to calibrate (else read `calibration_from`) and whether
    the sensitivity includes the variants that need programs of their own (the
    elastic joint, the lagging winch)."""

    duration_s: float = 120.0
    calibrate: bool = True
    calibration_from: Path = COMMITTED_REPORT
    static_variants: bool = True
    sway_plot_s: float = 30.0


FULL = Settings()
QUICK = Settings(duration_s=30.0, calibrate=False, static_variants=False, sway_plot_s=20.0)
"""For CI: 30 s runs (a steady window of 10 s, shorter than ss3's 13 s roll: its
numbers are not the comparison), the committed calibration, no joint or winch
variants."""


def band_deg(summary: dict) -> float:
    """The +-band a run 'stabilises at': the largest steady |angle| of the four, deg
    (`steady_deg`, which `summaries` adds to each run's summary)."""
    return float(max(summary["steady_deg"]["max_abs"].values()))


def half_range_deg(summary: dict) -> float:
    """The largest steady amplitude (half of max - min) of the four angles, deg."""
    return float(max(summary["amplitude_deg"].values()))


def steady_deg(traj) -> dict:
    """The largest |angle| (Hermite reading, `analysis.metrics.max_abs_deg`) and the mean of
    each angle over the last third of a run, deg."""
    t, q, qd = (np.asarray(getattr(traj, k)) for k in ("t", "q", "qd"))
    w = slice(_metrics._window(t.shape[0]), None)
    peak = np.asarray(_metrics.max_abs_deg(jnp.asarray(q[w]), jnp.asarray(qd[w]), jnp.asarray(t[w])))
    return {"max_abs": dict(zip(_metrics.ANGLES, map(float, peak))),
            "mean": dict(zip(_metrics.ANGLES, map(float, np.degrees(q[w].mean(0)))))}


# ---------------------------------------------------------------------------------
# Parameters


def full_scale(gains: dict, sea: str = "ss3", control: str = "none") -> Params:
    """The full-scale preset under `sea` and `control` with `gains` (K, B, Ki, Ko)."""
    p = preset("full-scale", sea, control)
    for name, v in gains.items():
        p = set_param(p, name, float(v))
    return p


def prototype_from_fit(fit: dict, sea: str, control: str) -> Params:
    """The prototype preset with the Table 2 fit's values (`fitted_values`) and clamp."""
    p = preset("prototype", sea, control)
    for name, v in fit["fitted_values"].items():
        p = set_param(p, name, float(v))
    return dataclasses.replace(p, rigid_clamp=fit.get("clamp", "rigid") == "rigid")


def read_table2_fit(path=TABLE2_FIT) -> dict:
    doc = _read_json(path, "it", f"`mtaps identify --table2 --out {path}`")
    if doc.get("kind") != "mtaps-jax table2 fit" or not isinstance(doc.get("fitted_values"), dict):
        raise ParameterError(f"{path} is not a Table 2 fit (`mtaps identify --table2` writes one)")
    return doc


def with_reach(p: Params, reach: float) -> Params:
    """`p` with the operators' hands `reach` m from the SBP's tip at rest (`model.presets.hands`)."""
    hand_in, hand_out = hands(p.crane, p.bodies, reach)
    return eqx.tree_at(lambda q: (q.operators.hand_in, q.operators.hand_out), p, (hand_in, hand_out))


def _reach(name: str) -> float:
    return float(_preset_values(name)[3]["reach"])


@dataclasses.dataclass(frozen=True)
class Variant:
    """A value the paper does not give, moved over its plausible range: `apply(p, v)`
    sets it; `static` when it changes the program (the clamp, the winch's state)."""

    name: str
    label: str
    unit: str
    nominal: float | None  # None: the preset's rigid clamp, or no limit
    values: tuple
    why: str
    static: bool = False

    def apply(self, p: Params, v: float) -> Params:
        if self.name == "reach":
            return with_reach(p, v)
        if self.name == "kappa":
            k = v * float(p.bodies.m2 * p.g * p.bodies.L2)
            p = set_param(set_param(p, "joint_stiffness", k), "joint_damping", JOINT_DAMPING[v])
            return dataclasses.replace(p, rigid_clamp=False)
        if self.name == "B_per_K":
            return set_param(p, "B", v * float(p.taglines.K))
        if self.name == "winch_rate":  # the tuned tables' lag with a rate limit
            return set_param(set_param(p, "winch_tau", WINCH_TAU_S), "winch_rate", v)
        p = set_param(p, self.name, v)
        if self.name == "theta2y":  # the hands stay where they stand from the tip
            p = with_reach(p, _reach("full-scale"))
        return p


JOINT_DAMPING = {17.4: 2.56e3, 81.5: 1.66e3}
"""N m s/rad, the joint damping of each coupling kappa (docs/presets.md): the earlier
preset's and the similarity's."""
WINCH_TAU_S = 0.2
WINCH_RATE_N_PER_S = 4709.0
"""The tuned tables' winch (tuning/full-scale.toml): a 0.2 s lag, the rate limited to
4,709 N/s."""
VARIANTS = (
    Variant("m1", "ASPD mass m1", "kg", 300.0, (150.0, 600.0),
            "the paper gives the prototype's 5 kg only; the preset takes its ratio to the SBP, 1/2"),
    Variant("B_per_K", "MTAPS damping time B / K", "s", B_PER_K_S, (0.5 * B_PER_K_S, 2.0 * B_PER_K_S),
            "the band fixes K alone; B is tied to it at the preset's ratio"),
    Variant("L_OK", "boom tagline outlet L_OK", "m", 5.0, (3.5, 6.5), "not given"),
    Variant("theta2y", "luffing angle", "deg", 60.0, (50.0, 70.0), "not given"),
    Variant("reach", "operators' hands from the tip", "m", 4.0, (2.0, 6.0), "not given"),
    Variant("safe_force", "operator's force cap", "N", 239.0, (PAPER_SAFE_FORCE_N,),
            "Table 1 gives 239 N with its safety factor; the text says about 280 N"),
    Variant("kappa", "ASPD-SBP coupling kappa = k / (m2 g L2)", "1", None, (17.4, 81.5),
            "the kinematics clamp rigidly (Assumption 2); Table 2 bounds a joint from below only", static=True),
    Variant("winch_tau", "tagline winch lag, rate unlimited", "s", 0.0, (WINCH_TAU_S,),
            "the paper's winches are ideal (and its prototype's are not described); the tuned tables' lag",
            static=True),
    Variant("winch_rate", "tagline winch rate limit, with the 0.2 s lag", "N/s", None, (WINCH_RATE_N_PER_S,),
            "the tuned tables' winch: the lag and its rate limit", static=True),
)


# ---------------------------------------------------------------------------------
# Runs


SCENARIOS = tuple((sea, control, sway) for sea in SEAS
                  for control, sway in (("none", False), ("mtaps", False), ("hmclm", False),
                                        ("none", True), ("mtaps", True), ("hmclm", True)))
"""The full scale's runs for one parameter set: each sea uncontrolled, with the MTAPS
and with the HMCLM from rest (Figs. 4 to 7, and the rest runs of the initial sway's
settling), then the three from the 10 deg sway (Figs. 8 and 9; the uncontrolled one
for the animation)."""
PROTOTYPE_RUNS = (("stewart-fig11", "none"), ("stewart-fig11", "mtaps"),
                  ("stewart-table2", "none"), ("stewart-table2", "mtaps"), ("stewart-table2", "tuned"))
"""The prototype's runs: each programme uncontrolled and with the MTAPS at the Table 2
fit's K, and Table 2's with the committed prototype table's tuned MTAPS gains
("tuned", tuned under that programme only)."""


def _sway_y0():
    return initial_sway_deg(theta1=SWAY_DEG, theta2=SWAY_DEG)


def scenario_params(gains: dict | Callable[[str, str], dict],
                    base=None) -> list[tuple[Params, np.ndarray]]:
    """(params, y0) of each of `SCENARIOS` at `gains` (K, B, Ki, Ko; or a function of
    (sea, control) giving them); `base(p)`, if given, moves a value first (a `Variant`)."""
    out = []
    y_sway = np.asarray(_sway_y0())
    for sea, control, sway in SCENARIOS:
        p = full_scale(gains(sea, control) if callable(gains) else gains, sea, "none")
        if base is not None:
            p = base(p)
        p = check_params(with_control(p, control))
        out.append((p, y_sway if sway else np.zeros(8)))
    return out


@functools.cache
def _program():
    """Every run of a batch, saved on the metrics' grid, with its metrics."""
    def one(p, y0, ts, solver):
        traj = simulate(p, ts, y0, solver=solver, throw=False)
        return traj, _metrics.run_metrics(p, traj, y0)

    return jit(jax.vmap(one, in_axes=(0, 0, None, None)))


def run_batch(runs: list[tuple[Params, np.ndarray]], duration: float):
    """Solve `runs` (params, y0) in one compiled call over the CPU's devices, on the
    metrics' grid for `duration` s. Returns (trajectories, metrics), NumPy, one entry
    per run; a failed solve raises `SolveError`."""
    n = len(runs)
    devices = len(jax.devices())
    padded = runs + [runs[-1]] * (-n % devices)
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[p for p, _ in padded])
    y0 = jnp.asarray(np.stack([y for _, y in padded]))
    rate, _ = _metrics.metric_rate(batch)
    ts = _metrics.metric_times(duration, rate)
    traj, m = _program()(spread(batch), spread(y0), ts, SolverConfig())
    traj, m = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], (traj, m))
    check_status(m["status"])
    pick = lambda tree, i: jax.tree_util.tree_map(lambda x: x[i], tree)  # noqa: E731
    return [pick(traj, i) for i in range(n)], [pick(m, i) for i in range(n)]


def summaries(runs, trajs, metrics) -> dict:
    """`analysis.metrics.summary` of each of `SCENARIOS` (the first len(SCENARIOS) runs), keyed
    (sea, control, sway), with reductions against the sea's uncontrolled run and the
    initial sway's settling against the same control from rest."""
    index = {key: i for i, key in enumerate(SCENARIOS)}
    out = {}
    for key, i in index.items():
        sea, control, sway = key
        none = index[(sea, "none", False)]
        rest = index[(sea, control, False)]
        p, y0 = runs[i]
        out[key] = _metrics.summary(
            p, trajs[i], None if control == "none" else trajs[none], y0,
            metrics=metrics[i], none_metrics=None if control == "none" else metrics[none],
            rest_traj=trajs[rest] if sway else None)
        out[key]["steady_deg"] = steady_deg(trajs[i])
    return out


def full_scale_numbers(s: dict) -> dict:
    """The reproduced full-scale numbers from `summaries`: bands and settling per sea,
    mean reductions over the four angles and both seas."""
    out = {}
    for control in ("mtaps", "hmclm"):
        out[f"band_{control}"] = {sea: band_deg(s[(sea, control, False)]) for sea in SEAS}
        out[f"half_range_{control}"] = {sea: half_range_deg(s[(sea, control, False)]) for sea in SEAS}
        out[f"offset_{control}"] = {sea: max(s[(sea, control, False)]["steady_deg"]["mean"].values(), key=abs)
                                    for sea in SEAS}
        red = [s[(sea, control, False)]["reduction_pct"]["mean"] for sea in SEAS]
        out[f"reduction_{control}"] = None if None in red else float(np.mean(red))
        out[f"settling_{control}"] = {sea: s[(sea, control, True)]["transient_settling_s"] for sea in SEAS}
        out[f"area_{control}"] = {sea: s[(sea, control, False)]["projected_area_m2"] for sea in SEAS}
        out[f"operator_{control}"] = {sea: {
            "peak_N": max(s[(sea, control, False)]["peak_operator_force_N"].values()),
            "saturation_pct": s[(sea, control, False)]["saturation_pct"]["operator"],
            "tension_saturation_pct": s[(sea, control, False)]["saturation_pct"]["tension"],
        } for sea in SEAS}
    a, b = out["reduction_mtaps"], out["reduction_hmclm"]
    out["improvement"] = None if a is None or b is None else b - a
    out["warnings"] = sorted({w for summ in s.values() for w in summ["validity"]["warnings"]})
    out["invalid_runs"] = [f"{sea} {LABEL[control]}" + (f" from {SWAY_DEG:g} deg" if sway else " from rest")
                           for (sea, control, sway), summ in s.items() if not summ["validity"]["valid"]]
    out["valid"] = not out["invalid_runs"]
    return out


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
        q = jax.vmap(lambda p: simulate(p, ts, solver=solver, throw=False).q)(batch)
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


# ---------------------------------------------------------------------------------
# Tuned gains, prototype, sensitivity


def tuned_rows(path=TUNED_TABLES["full-scale"]) -> dict:
    """The committed full-scale gain table's MTAPS and joint HMCLM rows by (sea, control):
    the gains, and the table's own nominal figures (its runs: from the 10 deg sway,
    verified with the 0.2 s winch), which the report does not compare; it runs the
    gains in its own scenarios instead."""
    path = Path(path)
    doc = _read_json(path, "it", "`mtaps tune --config tuning/full-scale.toml`")
    out = {}
    for r in doc.get("rows", []):
        if r.get("kind") not in ("mtaps", "hmclm") or r.get("sea") not in SEAS:
            continue
        amp = [r[f"amplitude_{a}_deg"] for a in _metrics.ANGLES]
        out[(r["sea"], r["kind"])] = {
            "gains": {g: r[g] for g in ("K", "B", "Ki", "Ko") if r.get(g) is not None},
            "band_deg": float(max(amp)), "reduction_mean_pct": r["reduction_mean_pct"],
            "transient_settling_s": r["transient_settling_s"], "status": r.get("violated") or "constraints met",
        }
    missing = [f"{sea} {c}" for sea in SEAS for c in ("mtaps", "hmclm") if (sea, c) not in out]
    if missing:
        raise ParameterError(f"{path} has no row for {', '.join(missing)}; the reproduction runs each sea's tuned "
                             "MTAPS and HMCLM gains")
    return {"source": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
            "winch_tau_s": doc.get("winch_tau_s"), "rows": out}


PROTOTYPE_TUNED_SEA = "stewart-table2"


def prototype_tuned_gains(path=TUNED_TABLES["prototype"]) -> dict:
    """The committed prototype table's MTAPS gains (K, B), tuned under Table 2's
    programme (`PROTOTYPE_TUNED_SEA`) on the plain preset with its Froude-scaled
    winch; the report runs them with ideal winches."""
    doc = _read_json(path, "it", "`mtaps tune --config tuning/prototype.toml`")
    row = next((r for r in doc.get("rows", []) if r.get("kind") == "mtaps" and r.get("sea") == PROTOTYPE_TUNED_SEA),
               None)
    if row is None:
        raise ParameterError(f"{path} has no MTAPS row for {PROTOTYPE_TUNED_SEA}")
    return {"K": float(row["K"]), "B": float(row["B"])}


def prototype_runs(fit: dict, tuned: dict):
    """(params, y0) of each of `PROTOTYPE_RUNS`, from rest, with the Table 2 fit's
    values (and the `tuned` gains for the tuned runs)."""
    out = []
    for sea, c in PROTOTYPE_RUNS:
        p = with_control(prototype_from_fit(fit, sea, "none"), "mtaps" if c == "tuned" else c)
        for name, v in (tuned.items() if c == "tuned" else ()):
            p = set_param(p, name, v)
        out.append((check_params(p), np.zeros(8)))
    return out


def _prototype_summaries(runs, trajs, metrics) -> dict:
    out = {}
    for i, (sea, control) in enumerate(PROTOTYPE_RUNS):
        none = PROTOTYPE_RUNS.index((sea, "none"))
        out[(sea, control)] = _metrics.summary(
            runs[i][0], trajs[i], None if control == "none" else trajs[none], runs[i][1],
            metrics=metrics[i], none_metrics=None if control == "none" else metrics[none])
    return out


def _table2_numbers(s: dict, trajs, control: str = "mtaps") -> dict:
    """Table 2's amplitudes and reductions and Fig. 11's range of the prototype's
    `control` runs ("mtaps" or "tuned")."""
    amp_none = s[("stewart-table2", "none")]["amplitude_deg"]
    amp = s[("stewart-table2", control)]["amplitude_deg"]
    red = s[("stewart-table2", control)]["reduction_pct"]
    out = {}
    for a in _metrics.ANGLES:
        out[f"table2_none_{a}"] = amp_none[a]
        out[f"table2_mtaps_{a}"] = amp[a]
        out[f"table2_reduction_{a}"] = red[a]
    out["table2_reduction_mean"] = red["mean"]
    out["table2_reduction_aspd"] = float(np.mean([red["theta1"], red["psi1"]]))
    out["table2_reduction_sbp"] = float(np.mean([red["theta2"], red["psi2"]]))
    if ("stewart-fig11", control) in PROTOTYPE_RUNS:
        q = np.degrees(np.asarray(trajs[PROTOTYPE_RUNS.index(("stewart-fig11", control))].q))
        w = slice(_metrics._window(q.shape[0]), None)
        out["fig11_range"] = float(np.max(q[w].max(0) - q[w].min(0)))
    return out


def variant_runs(gains: dict, static: bool) -> list[tuple[Variant, float, list]]:
    """(variant, value, its `SCENARIOS` runs) of each `VARIANTS` value, the continuous
    ones (`static` False) or those that need a program of their own (True)."""
    return [(v, value, scenario_params(gains, base=lambda p, v=v, value=value: v.apply(p, value)))
            for v in VARIANTS if v.static == static for value in v.values]


def _numbers_of(parts, trajs, metrics) -> dict:
    """{(variant, value): `full_scale_numbers`} of `variant_runs` solved in one batch."""
    out, n = {}, len(SCENARIOS)
    for k, (v, value, runs) in enumerate(parts):
        out[(v, value)] = full_scale_numbers(summaries(runs, trajs[k * n:(k + 1) * n], metrics[k * n:(k + 1) * n]))
    return out


def sensitivity(gains: dict, nominal: dict, continuous: dict, duration: float, *, static: bool,
                progress=None) -> list[dict]:
    """How each reproduced full-scale number moves when each `VARIANTS` value moves,
    at the calibrated `gains` (not recalibrated). `continuous`: the numbers of the
    continuous variants (solved with the main runs); each static variant (the joint,
    the winch) is solved here in a program of its own, or left out (and said so)
    without `static`."""
    results = dict(continuous)
    groups = {}  # one program per static signature (the clamp, the winch's state)
    for part in variant_runs(gains, True):
        p = part[2][0][0]
        groups.setdefault((p.rigid_clamp, p.winch_lag), []).append(part)
    for parts in groups.values():
        if not static:
            results.update({(v, value): None for v, value, _ in parts})
            continue
        runs = [r for _, _, rs in parts for r in rs]
        if progress is not None:
            names = sorted({v.label for v, _, _ in parts})
            print(f"reproduce: sensitivity to the {' and the '.join(names)} ({len(runs)} runs, a program of their "
                  "own)", file=progress, flush=True)
        results.update(_numbers_of(parts, *run_batch(runs, duration)))
    return [{"name": v.name, "label": v.label, "unit": v.unit, "nominal": v.nominal, "value": value, "why": v.why,
             "numbers": num, "delta": None if num is None else _delta(num, nominal)}
            for v in VARIANTS for (w, value), num in results.items() if w is v]


SENSITIVE = ("band_mtaps", "band_hmclm", "reduction_mtaps", "reduction_hmclm", "improvement", "settling_mtaps",
             "settling_hmclm")
"""The reproduced numbers the sensitivity table follows."""


def _delta(num: dict, nominal: dict) -> dict:
    out = {}
    for k in SENSITIVE:
        a, b = num[k], nominal[k]
        if isinstance(a, dict):
            out[k] = {sea: None if a[sea] is None or b[sea] is None else a[sea] - b[sea] for sea in a}
        else:
            out[k] = None if a is None or b is None else a - b
    return out


# ---------------------------------------------------------------------------------
# The whole reproduction


def reproduce(settings: Settings = FULL, *, progress=sys.stderr) -> tuple[dict, dict]:
    """Run the reproduction. Returns (result, artefacts): `result` JSON-ready (the
    calibration, every run's summary, the numbers, the sensitivity), `artefacts` the
    trajectories the figures draw."""
    t0 = time.perf_counter()
    numbers = paper_numbers()
    fit = read_table2_fit()
    tuned = tuned_rows()
    if settings.calibrate:
        cal = calibrate(settings.duration_s, progress=progress)
    else:
        cal = read_calibration(settings.calibration_from)
        cal = {**cal, "read_from": str(settings.calibration_from)}
    gains = cal["gains"]
    if progress is not None:
        print(f"reproduce: {2 * len(SCENARIOS)} full-scale (calibrated and tuned gains), {len(PROTOTYPE_RUNS)} "
              "prototype runs and "
              f"{len(SCENARIOS) * sum(len(v.values) for v in VARIANTS if not v.static)} of the sensitivity, "
              f"{settings.duration_s:g} s each", file=progress, flush=True)
    main = scenario_params(gains)
    tuned_gains = lambda sea, control: tuned["rows"][(sea, control)]["gains"] if control != "none" else {}  # noqa: E731
    tuned_runs = scenario_params(tuned_gains)
    proto = prototype_runs(fit, prototype_tuned_gains())
    parts = variant_runs(gains, False)  # the continuous variants share the main runs' program
    n, k = len(main), 2 * len(main)
    m = k + len(proto)
    trajs, metrics = run_batch(main + tuned_runs + proto + [r for _, _, rs in parts for r in rs],
                               settings.duration_s)
    s = summaries(main, trajs[:n], metrics[:n])
    ts = summaries(tuned_runs, trajs[n:k], metrics[n:k])
    ps = _prototype_summaries(proto, trajs[k:m], metrics[k:m])
    sim = full_scale_numbers(s)
    sim.update(_table2_numbers(ps, trajs[k:m]))
    sim["safe_force"] = safety()["safe_force_N"]
    tuned_sim = full_scale_numbers(ts)
    tuned_sim.update(_table2_numbers(ps, trajs[k:m], "tuned"))  # no Fig. 11 range: tuned under Table 2's only
    sens = sensitivity(gains, sim, _numbers_of(parts, trajs[m:], metrics[m:]), settings.duration_s,
                       static=settings.static_variants, progress=progress)
    warnings = sorted({w for summ in [*s.values(), *ts.values(), *ps.values()] for w in summ["validity"]["warnings"]})
    result = {
        "schema_version": 1,
        "kind": "mtaps-jax reproduction",
        "settings": {"duration_s": settings.duration_s, "quick": not settings.calibrate,
                     "static_variants": settings.static_variants, "sway_plot_s": settings.sway_plot_s},
        "calibration": cal,
        "table2_fit": {"source": str(TABLE2_FIT.relative_to(ROOT)), "fitted_values": fit["fitted_values"],
                       "cost": fit.get("cost"), "clamp": fit.get("clamp")},
        "tuned": {"source": tuned["source"], "prototype_source": str(TUNED_TABLES["prototype"].relative_to(ROOT)),
                  "table_winch_tau_s": tuned["winch_tau_s"],
                  "rows": {f"{sea}/{c}": r for (sea, c), r in tuned["rows"].items()},
                  "prototype_gains": prototype_tuned_gains()},
        "simulated": sim,
        "runs": {f"{sea}/{c}" + ("/sway" if sway else ""): summ for (sea, c, sway), summ in s.items()},
        "prototype_runs": {f"{sea}/{c}": summ for (sea, c), summ in ps.items()},
        "tuned_simulated": tuned_sim,
        "comparison": comparison(numbers, sim, tuned_sim),
        "inconsistencies": inconsistencies(numbers),
        "sensitivity": sens,
        "warnings": warnings,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    artefacts = {"full": {key: trajs[i] for i, key in enumerate(SCENARIOS)},
                 "prototype": {key: trajs[k + i] for i, key in enumerate(PROTOTYPE_RUNS)},
                 "summaries": s, "prototype_summaries": ps}
    return result, artefacts


# ---------------------------------------------------------------------------------
# Comparison and the paper's own inconsistencies


NOTES = {
    "band_mtaps": "calibrated: the largest steady |angle|; K fitted to both seas at once (B = 0.075 s x K: the band "
                  "hardly moves with B). psi follows the roll, 13 s in both seas, so it scales with the roll's "
                  "amplitude from ss3 to ss4 whatever the gains: one band for both seas cannot hold",
    "band_hmclm": "calibrated: K_i = K_o fitted with K and B fixed; the operators' pull is capped at the safe force, "
                  "and they pull from one side, which shifts the sway off zero: see the calibration",
    "reduction_mtaps": "prediction at the calibrated gains, from the amplitudes (half-ranges), mean over the four angles "
                       "and both seas (the tuned row: its ss4 gains are those the band allowed under the lagging winch "
                       "they were tuned for)",
    "reduction_hmclm": "prediction at the calibrated gains, mean over the four angles and both seas",
    "improvement": "prediction: the difference of the two mean reductions, percentage points",
    "settling_hmclm": "prediction at the assumed B / K: time after which theta2 and psi2 stay within 0.5 deg of the "
                      "same run from rest (the paper's criterion is not stated)",
    "settling_mtaps": "prediction, as above",
    "fig11_range": "prediction: the largest peak-to-peak range of the four angles over the last third, prototype "
                   "under Fig. 11's programme with the MTAPS ('within a 1.2 deg range' read as peak to peak)",
    "safe_force": "Eq. 32 with Table 1 and its safety factor 1.2 gives 239.0 N; 280 N is the tip limit "
                  "(286.8 N) with a factor of 1.02 (docs/model.md, section 5)",
}


def _note(key: str) -> str:
    if key == "table2_none_theta1":
        return ("fitted: K and the roll and pitch axes' heights to Table 2's eight amplitudes "
                "(data/identified/prototype-table2.json)")
    if key.startswith(("table2_none_theta2", "table2_mtaps_theta2")):
        return "fitted; the rigid clamp gives theta2 = theta1, where the paper's differ"
    if key.startswith(("table2_none_", "table2_mtaps_")):
        return "fitted"
    if key.startswith("table2_reduction_"):
        return "follows from the fitted amplitudes; the paper's are whole percents of its amplitudes' ratios"
    return NOTES.get(key, "")


def comparison(numbers: dict, sim: dict, tuned: dict | None = None) -> list[dict]:
    """One row per paper number: its value, the simulator's at the calibrated gains
    (`sim`) and at the committed tables' tuned gains (`tuned`, the same scenarios), the
    difference (calibrated - paper), a note."""
    rows = []
    for key, num in numbers.items():
        v = sim.get(key)
        diff = None
        if isinstance(v, dict):
            diff = {k: None if x is None else x - num.value for k, x in v.items()}
        elif v is not None:
            diff = v - num.value
        t = None if tuned is None or key == "safe_force" else tuned.get(key)
        rows.append({"id": key, "kind": num.kind, "source": num.source, "paper": num.value, "unit": num.unit,
                     "simulated": v, "tuned": t, "difference": diff, "note": _note(key)})
    return rows


def inconsistencies(numbers: dict) -> list[dict]:
    """The paper's own inconsistencies, with the arithmetic, computed from data/ and
    the package where they are numbers."""
    t2 = paper_table2()
    red = 100.0 * (1.0 - t2["mtaps"] / t2["none"])
    printed = [numbers[f"table2_reduction_{a}"].value for a in _metrics.ANGLES]
    sf = safety()
    a, b = numbers["reduction_mtaps"].value, numbers["reduction_hmclm"].value
    a_band, h_band = numbers["band_mtaps"].value, numbers["band_hmclm"].value
    seas = [sea_state(sea, "full-scale") for sea in SEAS]
    roll = [round(math.degrees(float(np.max(np.abs(np.asarray(x.amplitude)[0])))), 6) for x in seas]
    period = float(np.asarray(seas[0].period)[0, int(np.argmax(np.abs(np.asarray(seas[0].amplitude)[0])))])
    return [
        {"what": "Table 2's reductions against its amplitudes",
         "arithmetic": "100 (1 - with / without) = " + ", ".join(f"{x:.2f}" for x in red)
                       + " % (theta1, psi1, theta2, psi2) against the printed " + ", ".join(f"{x:g}" for x in printed)
                       + f" %; means {red[:2].mean():.1f} (ASPD), {red[2:].mean():.1f} (SBP), {red.mean():.1f} % overall "
                       f"against the printed {numbers['table2_reduction_aspd'].value:g}, "
                       f"{numbers['table2_reduction_sbp'].value:g}, {numbers['table2_reduction_mean'].value:g} % "
                       "(which average the printed whole percents; psi2's 90.72 % is printed as 90)"},
        {"what": "'about 10 %' improvement",
         "arithmetic": f"{b:g} - {a:g} = {b - a:.1f} percentage points; relative to the MTAPS's, "
                       f"{100 * (b - a) / a:.1f} %; the residual sway falls from {100 - a:.1f} to {100 - b:.1f} %, "
                       f"by a factor {(100 - a) / (100 - b):.2f}"},
        {"what": "Eq. 30 against Eq. 31",
         "arithmetic": "Eq. 30, m_h g L sin psi_h <= F cos psi_h H, is a lower bound on F; Eq. 31 states the upper "
                       "bound F <= m_h g L sin psi_h / (H cos psi_h), the condition for not tipping; the model uses "
                       "Eq. 31"},
        {"what": "280 N against Table 1",
         "arithmetic": f"slip (Eq. 29) {sf['slip_limit_N']:.1f} N, tip (Eq. 31) {sf['tip_limit_N']:.1f} N; the "
                       f"smaller over the safety factor {sf['safety_factor']:g} is {sf['safe_force_N']:.1f} N, not "
                       f"280 N (280 N is the tip limit over {sf['tip_limit_N'] / PAPER_SAFE_FORCE_N:.3f})"},
        {"what": "Fig. 11's excitation against Table 2's",
         "arithmetic": "Fig. 11: theta_1x = 4 sin(pi t/3), theta_1y = 3 sin(pi t/5) deg; Table 2 (said to "
                       "reorganise Fig. 11's data): 6 sin(pi t/5), 4 sin(pi t/6) deg. The two cannot be one record; "
                       "the prototype is run under each (stewart-fig11, stewart-table2)"},
        {"what": "Eq. 24's signs",
         "arithmetic": "for theta1' > 0 it sets F_1x = delta and F_4x = -K theta1 - B theta1' + F_1x, which for a "
                       "positive sway commands line K below its minimum (clipped away by Eq. 25), and it switches "
                       "on the rate's sign rather than the demanded force's; the model implements the stated intent "
                       "(docs/model.md, section 5)"},
        {"what": "Eq. 1 against Eq. 2",
         "arithmetic": "Eq. 1 puts P1 at x = L1 sin theta1, z = -L1 cos theta1 with no cos psi1: not on the sphere "
                       "of radius L1 when psi1 != 0: |P1 - D|^2 = L1^2 (1 + sin^2 psi1), the cable "
                       f"{100 * (math.sqrt(1 + math.sin(math.radians(10)) ** 2) - 1):.1f} % long at psi1 = 10 deg; "
                       "Eq. 2 is on it, and Eq. 1 is its small-psi form; the model uses Eq. 2"},
        {"what": "Eq. 21 adds a moment to forces",
         "arithmetic": "Eq. 21 sums forces (N) and F_ih L_ih (N m); it also writes the SBP's inertia about the "
                       "joint as (1/3) m2 L2^2, four times too small for L2 = l/2; the equations of motion are "
                       "derived afresh (docs/model.md, section 4)"},
        {"what": "The ASPD-SBP coupling Table 2 implies",
         "arithmetic": f"with the MTAPS Table 2's theta2 {t2['mtaps'][2]:g} deg is below theta1 {t2['mtaps'][0]:g} "
                       "deg: the SBP sways less than the ASPD that holds it, which a rigid clamp (theta2 = theta1) "
                       "and an elastic joint (theta2 lags, above theta1) both miss; the kinematics omit whatever "
                       "acts on the SBP itself (docs/identification.md, 'The joint')"},
        {"what": "Eq. 7's sign",
         "arithmetic": "Eq. 7 gives S's z as L_OH sin theta2y + L_MN sin beta2 sin theta2y where Eq. 6 has - for N, "
                       "breaking the symmetry the text states; the model mirrors N (docs/model.md, section 2)"},
        {"what": "One band for both seas",
         "arithmetic": f"the text gives +-{a_band:g} deg (MTAPS) and +-{h_band:g} deg (HMCLM) for Figs. 4 and 6 alike, "
                       f"but ss4's roll is {roll[1]:g} / {roll[0]:g} = {roll[1] / roll[0]:.2f} times ss3's at the same "
                       f"{period:g} s period, and psi follows the roll: in a model near linear at these angles, one set "
                       "of gains cannot give both seas the same band"},
        {"what": "Sea state 3's pitch",
         "arithmetic": "'the pitch amplitude is 1.2 with a period of 8 s' has no unit; read as 1.2 deg, as ss4's "
                       "1.8 deg"},
    ]
