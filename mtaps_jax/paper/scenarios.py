"""The paper's scenarios as runs: the model variants the sensitivity compares
(`VARIANTS`), the scenarios of Figs. 4 to 9 (`SCENARIOS`) and of the prototype's
Fig. 11, Fig. 12 and Table 2 (`PROTOTYPE_RUNS`), run as one compiled batch each
(`run_batch`) and reduced to the numbers the paper reports."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis.batch import spread
from ..analysis.engine import batch_apply, samples_in_loop
from ..model.params import Params, check_params, set_param
from ..model.presets import initial_sway_deg, with_control
from ..model.simulate import SolverConfig, check_status, simulate
from .inputs import (
    B_PER_K_S,
    LABEL,
    PAPER_SAFE_FORCE_N,
    SEAS,
    SWAY_DEG,
    _reach,
    band_deg,
    full_scale,
    half_range_deg,
    prototype_from_fit,
    steady_deg,
    with_reach,
)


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
"""The tuned tables' winch (the packaged tuning/full-scale.toml): a 0.2 s lag, the rate limited to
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
    """Every run of a batch, saved on the metrics' grid, with its metrics, on the
    batch engine (`analysis.engine`, the backend's default; independent solves
    evaluate their samples in a loop, `simulate`'s `sample_loop`)."""
    loop = samples_in_loop(None)

    def one(p, y0, ts, solver):
        traj = simulate(p, ts, y0, solver=solver, throw=False, sample_loop=loop)
        return traj, _metrics.run_metrics(p, traj, y0)

    return jit(lambda batch, y0, ts, solver: batch_apply(lambda a: one(a[0], a[1], ts, solver), (batch, y0)))


def run_batch(runs: list[tuple[Params, np.ndarray]], duration: float):
    """Solve `runs` (params, y0) in one compiled call over the devices (the batch
    engine), on the metrics' grid for `duration` s. Returns (trajectories, metrics), NumPy, one entry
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
