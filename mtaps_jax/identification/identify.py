"""Parameter identification from records: fit the model's unknown parameters to
measured swing angles (and tensions) through the diffrax solve.

A record (docs/data.md) becomes an `Experiment`: the rig's parameters from its
metadata, its measured platform angles as the excitation, its initial state, the
channels to fit and their noise. `identify` fits several experiments jointly: each
keeps its own excitation, control and gains; free parameters are shared by all
records unless named `NAME@RECORD` (docs/identification.md).

The residual of channel c at sample k is (model + bias - measured) / sigma_c: angles
in rad and tensions in N mix through their noise. Experiments of equal length and
structure are simulated as one vmapped batch. The fit's quality (reduced chi-square,
RMS per channel, whiteness) is checked by `identification.quality.assess`; records left out of the
fit can be predicted with the estimates (`validate`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from .._errors import FitError, ParameterError, require_x64
from .._xla import jit
from ..analysis.metrics import metric_rate, metric_times, validity, validity_warnings
from ..model import params as _params
from ..model.kinematics import _rz, direction, rotation_matrix
from ..model.params import LINE_NAMES, PARAMETERS, WINCH_NAMES, Params, check_params, set_param
from ..model.presets import PRESETS, preset, with_control, with_sea
from ..model.simulate import SolverConfig, check_status, simulate
from ..sea.records import SWING, UNITS, Record, read_record
from .estimate import FreeParameter, least_squares, uncertainty
from .quality import MAX_RMS_SIGMA, assess, channel_fit
from .starts import SENSITIVITY as _SENSITIVITY
from .starts import (
    excitation_frequencies,
    initial_samples,
    initial_state,
    merge_peaks,
    mode_range,
    scatter,
    spectral_peaks,
    spectral_start,
)

SCHEMA_VERSION = 3
"""2: `residual_variance` is the reduced chi-square cost / dof for every fit (in 1 it
was fixed at 1 where sigma was stated); `quality`, `validity`, `validation`,
`covariance` and `provenance` added. 3: `preset`, the preset the records name (null
when they name different ones), which `tune --from-fit` checks."""
TENSIONS = tuple(f"tension_{n}" for n in LINE_NAMES)
FITTABLE = SWING + TENSIONS + ("cable_tension",)
"""Channels a fit can use: the four swing angles, the taglines' tensions, the hoist
cable's tension."""
NOISE_FLOOR = 1e-9
"""Smallest accepted noise (SI units): a noise-free record (a simulation written to
CSV) still gets finite weights; its residual variance then sets the error bars."""
FIT_SOLVER = SolverConfig(adjoint="forward", max_steps=20_000)
"""Forward-mode adjoint for `jax.linearize`/`jacfwd`. The default tolerances (rtol
1e-6, atol 1e-8) keep the model's error near 1e-7 rad, four orders under a 0.05 deg
(8.7e-4 rad) sensor noise; 1e-7 costs 1.6x the steps for no change in the estimates.
A 60 s prototype record takes ~1,100 steps; the step limit (18x that) makes a trial
point with absurd parameters fail fast: a failed solve gives NaN residuals, which the
optimiser rejects (the final optimum is checked, `identify`)."""
JACOBIAN_RTOL, JACOBIAN_ATOL = 1e-4, 1e-6
"""Tolerances of the solves that give the iterations' Jacobians: a Gauss-Newton
direction needs the Jacobian to ~1e-3, and these take a third of the steps of the
fit's own tolerances. Costs, and the Jacobian at the optimum (the covariance), use
`FIT_SOLVER`'s."""
HORIZONS_S = (2.5, 5.0, 10.0, 20.0, 40.0)
"""Fixed windows of the growing-horizon continuation (s), as `horizons=HORIZONS_S`
gives them; by default the windows come from the model (`model_horizons`)."""
FIRST_WINDOW_PERIODS = 2.0
"""The first window spans two periods of the fastest mode (the linearised model's at
the start, or the records' fastest spectral peak, whichever is faster): a start 30 %
off that mode's frequency slips 0.6 of a period over it, inside the basin of the
right minimum; each later window doubles the last."""
MIN_WINDOW_SAMPLES = 20
"""No window shorter than 20 samples of the records."""
SHARED_PERIODS = 2.0
"""The multi-start's starts share the windows up to two periods of the slowest mode
(the cable's pendulum): by then a start in a wrong valley has shown its misfit."""
DEFAULT_STARTS = 6
"""Starts of the multi-start (`starts`): the data's, the user's and a seeded scatter;
six keep the README's example within 1.5 x the single start's time
(docs/identification.md)."""
KEEP_STARTS = 2
"""Starts that go on from the shared windows to the full records."""
SCATTER_LOG = math.log(1.5)
"""Standard deviation of the scatter of a positive parameter about its start (log):
a factor of 1.5."""
SCATTER_SCALES = 1.0
"""The scatter of a signed parameter, in its internal scales (1 deg for an angle)."""
SCATTER_SEED = 0
BOUND_TOLERANCE = 1e-6
"""An estimate within this (internal coordinate) of its plausible bound stopped there."""
DEFAULT_SPAN = 10.0
"""Where a parameter has no plausible range, the scatter and the spectral search stay
within a factor of 10 of its start (10 internal scales for a signed one)."""
PARAM_SCALES = {"m": 0.1, "deg": 1.0, "N": 1.0}
"""Scale of a signed parameter's internal coordinate (value / scale), by unit."""
SINGLE_CENTRE = {"roll_axis_z": 0.0, "pitch_axis_z": 0.0}
"""The axes of a record whose `parameters` name every parameter but the two axes: a
whole table written before the model had them (docs/data.md)."""
FITTED_PRESET_VALUES = {"prototype": ("roll_axis_z", "pitch_axis_z", "K")}
"""Per preset, the parameters whose preset values were fitted (to the paper's Table 2,
docs/presets.md) rather than taken from the rig: a record's `parameters` table that
leaves one out gets the fit's value, which is worth a warning."""
ASSUMED_JOINT = ("joint_stiffness", "joint_damping")
"""The joint's values, which the presets assume (they clamp rigidly; Table 2 bounds the
prototype's stiffness from below only): a record of the elastic joint that leaves one
out gets a warning of its own."""
NAME_SCALES = {"roll_axis_z": 1.0, "pitch_axis_z": 1.0}
"""Scales by name, where the unit's misleads: Table 2's amplitudes move by only 0.1 to
0.3 deg per metre of an axis's height, so a fit moves it by metres; in metres, the
optimiser's per-step limit allows 0.7 m a step instead of 0.07 m."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One record, ready to fit. Arrays in SI units (angles in rad)."""

    name: str
    params: Params
    ts: np.ndarray  # (n,) s
    y0: np.ndarray  # (8,) rad, rad/s
    channels: tuple[str, ...]
    data: np.ndarray  # (n, c) SI
    sigma: np.ndarray  # (c,) SI
    sigma_source: tuple[str, ...]
    frames: tuple[str, ...]  # per channel: "crane" or "earth"
    warnings: tuple[str, ...] = ()  # about the record's metadata, once per record
    omissions: dict = dataclasses.field(default_factory=dict)  # what the warnings come from
    peaks: tuple = ()  # `identification.starts.Peak`s of the swing channels, strongest first
    initial: dict = dataclasses.field(default_factory=dict)
    """How y0 was set: `source` per angle (metadata, rate columns, first samples) and,
    for the first samples, the estimate's standard errors (rad, rad/s)."""

    @property
    def units(self) -> tuple[str, ...]:
        return tuple("deg" if c in SWING else "N" for c in self.channels)


def estimate_noise(y: np.ndarray) -> float:
    """A channel's white-noise standard deviation from its third differences.

    For a signal sampled much faster than it moves, third differences remove the
    signal (they scale as (omega dt)^3) and leave noise with variance 20 sigma^2; the
    median absolute deviation makes the estimate robust to the odd fast transient.
    """
    d3 = np.diff(np.asarray(y, dtype=float), 3)
    if d3.size < 4:
        return float("nan")
    mad = np.median(np.abs(d3 - np.median(d3)))
    return float(1.4826 * mad / math.sqrt(20.0))


def _metadata_params(record: Record) -> tuple[Params, dict]:
    """The record's model parameters, and what its metadata leaves out of the preset's
    fitted or assumed values (`omission_warnings`)."""
    meta, path = record.metadata, record.path
    name = meta.get("preset")
    if name not in PRESETS:
        raise ParameterError(f"{path}.json: 'preset' must be one of {', '.join(PRESETS)}, got {name!r}")
    control = meta.get("control")
    try:
        p = preset(name, "calm", control or "none")
    except ParameterError as err:
        raise ParameterError(f"{path}.json: 'control': {err}") from None
    given = meta.get("parameters", {})
    if not isinstance(given, dict):
        raise ParameterError(f"{path}.json: 'parameters' must be an object {{name: {{value, unit}}}}")
    explicit_l2 = None
    for key, entry in given.items():
        if key not in PARAMETERS:
            raise ParameterError(f"{path}.json: parameters: unknown parameter {key!r} (see `mtaps params`)")
        if not isinstance(entry, dict) or "value" not in entry:
            raise ParameterError(f"{path}.json: parameters.{key}: give {{\"value\": ..., \"unit\": ...}}")
        unit = entry.get("unit", PARAMETERS[key].unit)
        if unit != PARAMETERS[key].unit:
            raise ParameterError(
                f"{path}.json: parameters.{key}: unit {unit!r}, expected {PARAMETERS[key].unit!r}"
            )
        value = entry["value"]
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParameterError(f"{path}.json: parameters.{key}: value {value!r} is not a finite number")
        p = set_param(p, key, float(value))
        if key == "L2":
            explicit_l2 = float(value)
    if explicit_l2 is not None:
        p = set_param(p, "L2", explicit_l2)
    # a table from before the winch had parameters describes the ideal winch (their 0)
    single_centre = set(PARAMETERS) - set(given) - set(WINCH_NAMES) == set(SINGLE_CENTRE)
    if single_centre:
        # A whole parameter table (every parameter but the axes, as `mtaps simulate --csv`
        # writes it) from before the model had roll and pitch axes of their own describes
        # the paper's single rotation centre.
        for key, value in SINGLE_CENTRE.items():
            p = set_param(p, key, value)
    omitted = [k for k in FITTED_PRESET_VALUES.get(name, ())
               if k not in given and not (single_centre and k in SINGLE_CENTRE)]
    law = meta.get("control_law", "smooth")
    clamp = meta.get("clamp", "joint")
    if law not in ("smooth", "exact") or clamp not in ("joint", "rigid"):
        raise ParameterError(f"{path}.json: control_law must be smooth or exact and clamp joint or rigid")
    assumed = [k for k in ASSUMED_JOINT if k not in given] if clamp == "joint" else []
    unused = {"none": ("K", "B", "Ki", "Ko"), "mtaps": ("Ki", "Ko")}.get(control or "none", ())
    omissions = {"file": f"{path.name}.json", "preset": name,
                 "fitted": {k: f"{PARAMETERS[k].to_edge(float(PARAMETERS[k].get(p))):g} {PARAMETERS[k].unit}"
                            for k in omitted if k not in unused},
                 "assumed": {k: f"{float(PARAMETERS[k].get(p)):g} {PARAMETERS[k].unit}" for k in assumed}}
    p = dataclasses.replace(p, smooth=law == "smooth", rigid_clamp=clamp == "rigid")
    p = with_control(p, control or "none")
    p = with_sea(p, record.ship_motion())
    try:
        return check_params(p), omissions
    except ParameterError as err:
        raise ParameterError(f"{path}.json: {err}") from None


def omission_warnings(omissions: dict, free=()) -> list[str]:
    """The warnings of a sidecar that leaves out values the preset fitted (Table 2) or
    assumed (the elastic joint's), less the parameters in `free` (a fit estimates them)
    and the gains of a control the record does not use."""
    texts = {
        "fitted": ("its parameters leave out {names}; the {preset} preset's values, fitted to the paper's Table 2 "
                   "rather than measured on a rig, are used ({values}; docs/presets.md); give the rig's values in "
                   "`parameters`, or free them"),
        "assumed": ("a record of the elastic joint whose parameters leave out {names}; the {preset} preset's assumed "
                    "values are used ({values}; the presets clamp rigidly, and Table 2 bounds the prototype's "
                    "stiffness from below only, docs/presets.md); give the rig's values, or free them"),
    }
    out = []
    for kind, text in texts.items():
        left = {k: v for k, v in omissions.get(kind, {}).items() if k not in free}
        if left:
            out.append(f"{omissions['file']}: " + text.format(
                names=", ".join(left), preset=omissions["preset"], values=", ".join(f"{k} {v}" for k, v in left.items())))
    return out


def _frame(meta: dict, channel: str) -> str:
    frames = meta.get("frames") or {}
    for key, text in frames.items():
        if channel in [k.strip() for k in key.split(",")]:
            return "earth" if "earth" in str(text).lower() else "crane"
    return "crane"


def experiment(
    record: Record | str | Path, *, channels=None, name: str | None = None, duration: float | None = None
) -> Experiment:
    """Prepare a record for fitting (reads it if given a path).

    `channels`: the columns to fit (default: every fittable one present, see
    `FITTABLE`). Noise per channel comes from the metadata's `noise` (in the column's
    unit) or, where it is absent, `estimate_noise`. `duration` keeps only the
    record's first `duration` seconds (quick fits).
    """
    rec = record if isinstance(record, Record) else read_record(record)
    if duration is not None:
        keep = rec.time - rec.time[0] <= duration
        if keep.sum() < 10:
            raise ParameterError(f"{rec.path}: duration {duration:g} s leaves {int(keep.sum())} samples; keep at least 10")
        rec = dataclasses.replace(rec, time=rec.time[keep], channels={k: v[keep] for k, v in rec.channels.items()})
    meta = rec.metadata
    present = [c for c in FITTABLE if c in rec.channels]
    if channels is None:
        channels = present
    channels = tuple(channels)
    for c in channels:
        if c not in FITTABLE:
            raise ParameterError(f"{rec.path}: channel {c!r} cannot be fitted; choose from {', '.join(FITTABLE)}")
        if c not in rec.channels:
            raise ParameterError(f"{rec.path}: no column {c!r} to fit (it has {', '.join(present)})")
    if not channels:
        raise ParameterError(f"{rec.path}: no channel to fit")
    params, omissions = _metadata_params(rec)
    noise = meta.get("noise", {}) or {}
    sigma, source = [], []
    for c in channels:
        if c in noise:
            v = noise[c]
            if not isinstance(v, (int, float)) or not v > 0:
                raise ParameterError(f"{rec.path}.json: noise.{c} must be a positive number, got {v!r}")
            sigma.append(float(v) * UNITS[rec.units[c]])
            source.append("metadata")
        else:
            sigma.append(estimate_noise(rec[c]))
            source.append("estimated")
    sigma = np.maximum(np.asarray(sigma), NOISE_FLOOR)
    peaks, initial = _record_peaks(rec), {}
    y0 = np.zeros(8)
    init = meta.get("initial_state_deg")
    fastest = max((p.frequency_hz for p in peaks), default=0.0)
    n0 = initial_samples(float(np.median(np.diff(rec.time))), fastest)
    for i, a in enumerate(SWING):
        if isinstance(init, dict) and a in init:
            y0[i] = math.radians(float(init[a]))
            initial[a] = {"source": "metadata"}
        elif a in rec.channels:
            angle, rate, angle_se, rate_se = initial_state(rec.time[:n0], rec[a][:n0])
            y0[i] = angle
            initial[a] = {"source": f"first {n0} samples", "angle_se_deg": math.degrees(angle_se)}
            if f"{a}_dot" not in rec.channels:
                y0[4 + i] = rate
                initial[a].update(rate_deg_s=math.degrees(rate), rate_se_deg_s=math.degrees(rate_se))
        if f"{a}_dot" in rec.channels:
            y0[4 + i] = rec[f"{a}_dot"][0]
            initial.setdefault(a, {})["rate_source"] = f"column {a}_dot"
    frames = tuple(_frame(meta, c) if c in SWING else "crane" for c in channels)
    data = np.stack([rec[c] for c in channels], axis=1)
    return Experiment(
        name=name or rec.path.name.removesuffix(".csv"),
        params=params,
        ts=np.asarray(rec.time, dtype=float),
        y0=y0,
        channels=channels,
        data=data,
        sigma=sigma,
        sigma_source=tuple(source),
        frames=frames,
        warnings=tuple(omission_warnings(omissions)),
        omissions=omissions,
        peaks=tuple(peaks),
        initial=initial,
    )


def _record_peaks(rec: Record):
    """The free-response peaks of a record's swing angles and of the joint's bend
    (theta2 - theta1, psi2 - psi1) (`identification.starts.spectral_peaks`), with the platform's own
    frequencies excluded, one per mode (`merge_peaks`), strongest first."""
    platform = np.stack([rec[c] for c in ("roll", "pitch", "heave") if c in rec.channels], axis=1)
    excitation = excitation_frequencies(rec.time, platform)
    series = {a: rec[a] for a in rec.swing}
    for a, b in (("theta1", "theta2"), ("psi1", "psi2")):
        if a in series and b in series:  # the relative motion: the joint's mode, without the swing's
            series[f"{b}-{a}"] = rec[b] - rec[a]
    peaks = [p for c, y in series.items() for p in spectral_peaks(rec.time, y, excitation=excitation, channel=c)]
    return merge_peaks(peaks)


# --- free parameters ---


def model_parameter(name: str, start, params: Params, *, label: str | None = None) -> FreeParameter:
    """A free model parameter (a name of `mtaps params`) starting at `start` (edge
    units; None: its value in `params`): log-scaled if positive, else linear on
    `PARAM_SCALES`. `label` names it in the fit (default: `name`)."""
    label = label or name
    if name not in PARAMETERS:
        known = ", ".join(PARAMETERS)
        raise ParameterError(
            f"unknown free parameter {name!r}; known: {known}, bias_<channel>, <angle>_0 (see `mtaps params`)"
        )
    spec = PARAMETERS[name]
    if spec.kind == "flag":
        raise ParameterError(f"{name} is a switch (0 or 1), not a parameter to fit")
    v0 = float(spec.to_edge(float(spec.get(params))) if start is None else start)
    to_si = math.pi / 180 if spec.is_angle else 1.0
    if spec.kind in ("positive", "nonneg"):
        if not v0 > 0:
            raise ParameterError(
                f"free parameter {label!r} starts at {v0:g} {spec.unit}; a positive parameter is fitted "
                "on a log scale and needs a positive start (give one with --start)"
            )
        return FreeParameter(label, v0, spec.unit, "log", to_si=to_si)
    scale = NAME_SCALES.get(name, PARAM_SCALES.get(spec.unit, 1.0))
    return FreeParameter(label, v0, spec.unit, "linear", scale=scale, to_si=to_si)


@dataclasses.dataclass(frozen=True)
class _Target:
    """What a free value sets: a model parameter, a channel's bias or an initial angle,
    in all experiments (record None) or one."""

    kind: str  # param | bias | initial
    key: str  # parameter name, channel, or angle index
    record: str | None


def _parse_free(names, experiments, start) -> tuple[list[FreeParameter], list[_Target]]:
    by_name = {e.name: e for e in experiments}
    free, targets = [], []
    seen = set()
    start = dict(start or {})
    for raw in names:
        base, _, rec = raw.partition("@")
        rec = rec or None
        if rec is not None and rec not in by_name:
            raise ParameterError(f"free parameter {raw!r}: no record named {rec!r} (records: {', '.join(by_name)})")
        scope = [by_name[rec]] if rec else experiments
        if base.startswith("bias_"):
            ch = base[5:]
            if not any(ch in e.channels for e in scope):
                raise ParameterError(f"free parameter {raw!r}: no fitted channel {ch!r} in the records")
            unit = "deg" if ch in SWING else "N"
            fp = FreeParameter(raw, float(start.pop(raw, 0.0)), unit, "linear",
                               scale=0.1 if unit == "deg" else 1.0, to_si=math.pi / 180 if unit == "deg" else 1.0)
            tgt = _Target("bias", ch, rec)
        elif base.endswith("_0") and base[:-2] in SWING:
            if rec is None:
                expanded = [f"{raw}@{e.name}" for e in experiments]
                for nm in expanded:
                    if nm not in names:
                        f2, t2 = _parse_free([nm], experiments, {nm: start[raw]} if raw in start else {})
                        free += f2
                        targets += t2
                start.pop(raw, None)
                continue
            i = SWING.index(base[:-2])
            v0 = math.degrees(by_name[rec].y0[i])
            fp = FreeParameter(raw, float(start.pop(raw, v0)), "deg", "linear", scale=1.0, to_si=math.pi / 180)
            tgt = _Target("initial", str(i), rec)
        else:
            fp = model_parameter(base, start.pop(raw, None), scope[0].params, label=raw)
            tgt = _Target("param", base, rec)
        if raw in seen:
            raise ParameterError(f"free parameter {raw!r} is given twice")
        seen.add(raw)
        free.append(fp)
        targets.append(tgt)
    if start:
        raise ParameterError(f"start values for parameters that are not free: {', '.join(start)}")
    return free, targets


# --- the residual ---


def _angles_earth(params: Params, t, q):
    """Crane-frame swing angles (n, 4) to the earth frame (as an IMU measuring
    absolute tilt reports them): each body's direction rotated by the slew and the
    ship's attitude, then read back as Eq. 2's angles."""
    def one(ti, qi):
        x, _, _ = params.sea.motion(ti)
        R = rotation_matrix(x[0], x[1], jnp.zeros_like(x[0]))
        out = []
        for th, ps in ((qi[0], qi[1]), (qi[2], qi[3])):
            e = R @ _rz(params.crane.slew, jnp.stack(direction(th, ps)[0]))
            out += [jnp.arctan2(e[0], -e[2]), jnp.arcsin(jnp.clip(-e[1], -1.0, 1.0))]
        return jnp.stack(out)

    return jax.vmap(one)(t, q)


def predict(params: Params, ts, y0, channels, frames, solver: SolverConfig = FIT_SOLVER):
    """The model's value of each channel (n, c), SI units."""
    traj = simulate(params, ts, y0, solver=solver, throw=False)
    earth = None
    cols = []
    for c, fr in zip(channels, frames):
        if c in SWING:
            i = SWING.index(c)
            if fr == "earth":
                earth = _angles_earth(params, traj.t, traj.q) if earth is None else earth
                cols.append(earth[:, i])
            else:
                cols.append(traj.q[:, i])
        elif c in TENSIONS:
            cols.append(traj.tension[:, TENSIONS.index(c)])
        else:
            cols.append(traj.cable_tension)
    return jnp.stack(cols, axis=1)


def _group_key(e: Experiment):
    return (e.ts.shape[0], e.channels, e.frames, jax.tree_util.tree_structure(e.params))


def _groups(experiments):
    groups: dict = {}
    for k, e in enumerate(experiments):
        groups.setdefault(_group_key(e), []).append(k)
    return list(groups.values())


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _build_residual(experiments, free, targets):
    """The weighted residual over all experiments and its data (args)."""
    groups = _groups(experiments)
    names = [e.name for e in experiments]
    args = []
    for idx in groups:
        es = [experiments[k] for k in idx]
        args.append({
            "params": _stack([e.params for e in es]),
            "ts": jnp.asarray(np.stack([e.ts for e in es])),
            "y0": jnp.asarray(np.stack([e.y0 for e in es])),
            "data": jnp.asarray(np.stack([e.data for e in es])),
            "sigma": jnp.asarray(np.stack([e.sigma for e in es])),
        })
    statics = [(experiments[idx[0]].channels, experiments[idx[0]].frames) for idx in groups]

    def masks(idx, tgt):
        return np.array([tgt.record is None or tgt.record == names[k] for k in idx])

    def residual(values, stage):
        args, horizon, solver = stage
        out = []
        for idx, a, (channels, frames) in zip(groups, args, statics):
            params, y0 = a["params"], a["y0"]
            bias = jnp.zeros(a["sigma"].shape, dtype=a["sigma"].dtype)
            for j, (f, tgt) in enumerate(zip(free, targets)):
                mask = masks(idx, tgt)
                if not mask.any():
                    continue
                v = values[j] * f.to_si
                if tgt.kind == "param":
                    cur = PARAMETERS[tgt.key].get(params)
                    params = set_param(params, tgt.key, jnp.where(mask, v, cur), edge_units=False)
                elif tgt.kind == "bias":
                    if tgt.key in channels:
                        col = channels.index(tgt.key)
                        bias = bias.at[:, col].add(jnp.where(mask, v, 0.0))
                else:
                    i = int(tgt.key)
                    y0 = y0.at[:, i].set(jnp.where(mask, v, y0[:, i]))
            # Integrate only over the window: later save times collapse onto its end.
            ts = jnp.minimum(a["ts"], a["ts"][:, :1] + horizon)
            pred = jax.vmap(lambda p, t, y: predict(p, t, y, channels, frames, solver))(params, ts, y0)
            r = (pred + bias[:, None, :] - a["data"]) / a["sigma"][:, None, :]
            inside = (a["ts"] - a["ts"][:, :1]) <= horizon  # the continuation's window
            out.append(jnp.where(inside[:, :, None], r, 0.0).ravel())
        return jnp.concatenate(out)

    return residual, args, groups


def _residual_blocks(experiments, groups, r) -> dict[str, np.ndarray]:
    """The weighted residual vector split per record, back in SI units: (n, c) of
    model + bias - measured."""
    out, offset = {}, 0
    for idx in groups:
        for k in idx:
            e = experiments[k]
            n, c = e.data.shape
            out[e.name] = r[offset : offset + n * c].reshape(n, c) * e.sigma
            offset += n * c
    return out


def _fit_quality(experiments, errors):
    """`identification.quality.channel_fit` per record: RMS residual (edge units), sigma and its
    source, RMS / sigma and the normalised fit."""
    return {e.name: channel_fit(e, errors[e.name]) for e in experiments}


@functools.cache
def _predict_jit(channels, frames):
    """`predict` jitted per channel layout (the parameters, times and solver traced)."""
    return jit(lambda p, ts, y0, solver: predict(p, ts, y0, channels, frames, solver))


def _apply_shared(e: Experiment, values, free, targets) -> tuple[Params, np.ndarray]:
    """Experiment `e`'s parameters with the fit's shared values (edge units, in the
    order of `free`), and the shared sensor biases on its channels (c,) SI. Values of
    one record (`NAME@RECORD`, initial angles) do not apply."""
    params = e.params
    bias = np.zeros(len(e.channels))
    for v, f, tgt in zip(values, free, targets):
        if tgt.record is not None:
            continue
        if tgt.kind == "param":
            params = set_param(params, tgt.key, v * f.to_si, edge_units=False)
        elif tgt.kind == "bias" and tgt.key in e.channels:
            bias[e.channels.index(tgt.key)] += v * f.to_si
    return params, bias


def _fitted_run(e: Experiment, values, free, targets) -> tuple[Params, np.ndarray]:
    """Experiment `e`'s parameters and initial state with every fitted value that
    applies to it: shared ones, its own (`NAME@RECORD`) and its initial angles."""
    params, y0 = e.params, np.array(e.y0, dtype=float)
    for v, f, tgt in zip(values, free, targets):
        if tgt.record not in (None, e.name):
            continue
        if tgt.kind == "param":
            params = set_param(params, tgt.key, v * f.to_si, edge_units=False)
        elif tgt.kind == "initial":
            y0[int(tgt.key)] = v * f.to_si
    return params, y0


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

# --- starts and windows ---


def _bounds(f: FreeParameter, target: _Target, params: Params) -> tuple[float, float]:
    """Edge-unit bounds within which starts are drawn: the parameter's plausible range
    (`model.params.plausible_range`, scaled by the record's own nominal values, `params`)
    for a model parameter, else `DEFAULT_SPAN` about its start."""
    if target.kind == "param":
        try:
            lo, hi = _params.plausible_range(target.key, params)  # edge units
            if f.transform == "log":
                lo = max(lo, f.start / 1e3, 1e-300)
            if lo < hi:
                return float(lo), float(hi)
        except (KeyError, ParameterError, TypeError):
            pass
    if f.transform == "log":
        return f.start / DEFAULT_SPAN, f.start * DEFAULT_SPAN
    return f.start - DEFAULT_SPAN * f.scale, f.start + DEFAULT_SPAN * f.scale


def _at_record_value(f: FreeParameter, target: _Target, params: Params) -> FreeParameter:
    """`f` started at its value in `params` (a model parameter's), so that `_bounds`
    scales a plausible range, or spans `DEFAULT_SPAN`, about the record's value rather
    than about a rough start."""
    if target.kind != "param":
        return f
    spec = PARAMETERS[target.key]
    value = float(spec.to_edge(float(spec.get(params))))
    return dataclasses.replace(f, start=value) if (value > 0 or f.transform == "linear") else f


def _data_start(exps, fparams, targets, explicit):
    """The start the records suggest: the shared positive parameters that move the
    model's modes, from the spectral peaks (`identification.starts.spectral_start`), and each
    record's initial state (already in its y0). Returns (report, start, data): edge-unit
    values for every free parameter, `start` with the explicitly started ones held at
    their given values in the search, `data` with every searchable one searched."""
    given = np.array([f.start for f in fparams], dtype=float)
    idx = [j for j, (f, t) in enumerate(zip(fparams, targets))
           if t.kind == "param" and t.record is None and f.transform == "log"]
    peaks = [list(e.peaks) for e in exps]

    def search(held):
        """The spectral search over the searchable parameters not in `held` (names)."""
        values = given.copy()
        free_idx = [j for j in idx if fparams[j].name not in held]
        names = [targets[j].key for j in free_idx]
        to_si = [fparams[j].to_si for j in free_idx]
        bases = [_apply_shared(e, values, fparams, targets)[0] for e in exps]
        # plausible ranges scaled by each parameter's value in the record, not by the start
        bounds = [tuple(b * s for b in _bounds(_at_record_value(fparams[j], targets[j], exps[0].params),
                                                 targets[j], exps[0].params)) for j, s in zip(free_idx, to_si)]
        found = spectral_start(bases, peaks, names, [values[j] * s for j, s in zip(free_idx, to_si)], bounds)
        mapped = {}
        for j, s, nm in zip(free_idx, to_si, names):
            if nm in found["names"]:
                values[j] = found["values"][names.index(nm)] / s
                mapped[fparams[j].name] = {"value": float(values[j]), "unit": fparams[j].unit}
        return values, mapped, found

    data, mapped, found = search(())
    held = [fparams[j].name for j in idx if fparams[j].name in explicit]
    start = search(held)[0] if held and mapped else data.copy()
    for j, f in enumerate(fparams):
        if f.name in explicit:
            start[j] = given[j]
    for nm, entry in mapped.items():
        entry["used"] = nm not in explicit
    report = {
        "peaks_hz": {e.name: [{"hz": round(p.frequency_hz, 5), "channel": p.channel, "snr": float(f"{p.snr:.3g}")}
                              for p in e.peaks] for e in exps},
        "parameters": mapped,
        "sensitivity": found["sensitivity"],
        "match_cost": {"start": found["cost_start"], "found": found["cost"]},
        "initial_state": {e.name: e.initial for e in exps},
        "note": "parameters whose d log f / d log p exceeds "
                f"{_SENSITIVITY} are set from the peaks through the linearised model; an explicit start wins "
                "(the others are then searched with it held; `parameters` are from the search of all)",
    }
    return report, start, data


def _mode_range(exps, values, fparams, targets) -> tuple[float, float]:
    """Hz, the fastest and slowest oscillating modes of the records at the start: the
    linearised model's (each record's parameters with the start's values) and the
    records' spectral peaks."""
    fast, slow = mode_range([_apply_shared(e, values, fparams, targets)[0] for e in exps])
    slow = slow if slow > 0 else math.inf
    for e in exps:
        for pk in e.peaks:
            fast, slow = max(fast, pk.frequency_hz), min(slow, pk.frequency_hz)
    return fast, (slow if math.isfinite(slow) else 0.0)


def model_horizons(fastest_hz: float, longest_s: float, dt: float) -> list[float]:
    """Windows (s) of the continuation: `FIRST_WINDOW_PERIODS` of the fastest mode (at
    least `MIN_WINDOW_SAMPLES` samples), doubling while shorter than the records."""
    if not fastest_hz > 0:
        return [h for h in HORIZONS_S if h < longest_s]
    h = max(FIRST_WINDOW_PERIODS / fastest_hz, MIN_WINDOW_SAMPLES * dt)
    out = []
    while h < longest_s:
        out.append(h)
        h *= 2.0
    return out


def _start_points(exps, fparams, targets, data_values, n, seed):
    """(n, k) edge-unit starting points and their kinds: the start, the data's start
    and the given one where they differ, then a seeded scatter about the first two
    within each parameter's bounds (`SCATTER_LOG`, `SCATTER_SCALES`)."""
    first = np.array([f.start for f in fparams], dtype=float)
    pts, kinds = [first], ["start"]
    candidates = []
    if data_values is not None:
        candidates.append((np.asarray(data_values, dtype=float), "data"))
    given = np.array([f.start for f in _parse_free([f.name for f in fparams], exps, None)[0]], dtype=float)
    candidates.append((given, "record"))
    for c, kind in candidates:
        if len(pts) < n and not any(np.allclose(c, p, rtol=1e-9, atol=0) for p in pts):
            pts.append(c)
            kinds.append(kind)
    if len(pts) < n:
        base = exps[0].params
        bounds = [_bounds(f, t, base) for f, t in zip(fparams, targets)]
        ib = [(f.to_internal(lo), f.to_internal(hi)) for f, (lo, hi) in zip(fparams, bounds)]
        spreads = [SCATTER_LOG if f.transform == "log" else SCATTER_SCALES for f in fparams]
        rng = np.random.default_rng(seed)
        centres = pts[:2]
        need = n - len(pts)
        for i in range(need):
            c = centres[i % len(centres)]
            u = scatter(rng, [f.to_internal(v) for f, v in zip(fparams, c)], spreads, ib, 1)[0]
            pts.append(np.array([float(f.from_internal(x)) for f, x in zip(fparams, u)]))
            kinds.append("scatter")
    return np.stack(pts[:n]), kinds[:n]


MINIMUM_TOLERANCE = 1e-3
"""Two starts reach the same minimum when their final costs agree to 0.1 %."""


def _starts_summary(table, fparams, best_cost):
    """The multi-start's table for the result: every start's values, its cost after
    the shared windows and its final cost where it went on, and how many of those
    that went on reached the best cost."""
    rows = []
    for entry in table:
        rows.append({"kind": entry.get("kind"),
                     "values": {f.name: v for f, v in zip(fparams, entry["values"])},
                     "shared_cost": entry["shared_cost"], "final_cost": entry["final_cost"],
                     "best": bool(entry.get("best", False))})
    finals = [r["final_cost"] for r in rows if r["final_cost"] is not None]
    same = sum(1 for c in finals if abs(c - best_cost) <= MINIMUM_TOLERANCE * max(best_cost, 1e-300))
    return {"count": len(rows), "kept": len(finals), "reached_best": same, "table": rows}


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



@dataclasses.dataclass(frozen=True)
class Fit:
    """An identification: `result` is the JSON-ready report (docs/identification.md);
    `experiments` the fitted records; `fitted[name]` the model (with biases) on each
    record's samples, (n, c) in SI units, for plots; `validation` and
    `predicted[name]` the same for the records predicted, not fitted."""

    result: dict
    experiments: tuple[Experiment, ...]
    fitted: dict
    validation: tuple[Experiment, ...] = ()
    predicted: dict = dataclasses.field(default_factory=dict)
    """The validation records and the model's prediction of each, (n, c) SI."""

    def __getitem__(self, key):
        return self.result[key]


def identify(
    records,
    free,
    *,
    start: dict | None = None,
    channels=None,
    duration: float | None = None,
    max_steps: int = 50,
    horizons=None,
    solver: SolverConfig = FIT_SOLVER,
    validate=(),
    starts: int = DEFAULT_STARTS,
    start_from_data: bool = True,
    seed: int = SCATTER_SEED,
    profile=(),
    progress=sys.stderr,
) -> "Fit":
    """Fit the free parameters to one or more records.

    **Arguments:**
    - `records`: paths, `Record`s or `Experiment`s.
    - `free`: parameter names as in `mtaps params`, optionally `NAME@RECORD` for one
      record only; `bias_<channel>` for a constant sensor bias (deg or N, shared by
      the records unless `@RECORD`); `<angle>_0` (e.g. `theta1_0`) for an initial
      angle, estimated per record.
    - `start`: starting values by free name (edge units; default: the record's).
    - `channels`: the channels to fit in every record (default: all fittable ones).
    - `duration`: fit only each record's first `duration` seconds.
    - `max_steps`: Levenberg-Marquardt steps at most (in the final stage).
    - `horizons`: the continuation's windows (s from each record's start): the fit
      first matches the records' first seconds, then ever longer spans, each stage
      from the last one's optimum, before the full records. A swing record is a
      poor least-squares landscape over its full length: 30 % off in the cable
      length puts a free swing whole cycles out of phase within a minute, in a
      valley of local minima; over its first periods the phase error is small.
      None (default): `model_horizons`, from the fastest mode; a tuple gives them
      (`HORIZONS_S`, the fixed windows); `()` fits the full records at once.
    - `starts`: how many starting points the multi-start runs (1: the start alone).
      The start itself (the data's values where `start_from_data`, the explicit
      `start` where given), the data's start and the record's or preset's values
      where they differ, and a seeded (`seed`) scatter about them within each
      parameter's plausible range go through the windows up to `SHARED_PERIODS`
      of the slowest mode as one batch; the `KEEP_STARTS` best go on to the full
      records and the lowest cost wins. The result's `starts` lists every one.
    - `profile`: free parameters whose profile likelihood to compute
      (`profile_likelihood`): intervals for a parameter whose Gauss-Newton interval
      is asymmetric or unbounded; the result's `profile[name]`.
    - `start_from_data`: start the parameters that set the model's frequencies
      from the records' spectra (`identification.starts.spectral_start`); an explicit `start`
      overrides it for the parameters it names. The result's `start_from_data`
      reports the peaks, the mapping and each record's initial state.
    - `validate`: records (paths, `Record`s or `Experiment`s, prepared with
      `channels` and `duration`) not used in the fit, predicted with its shared
      values (`NAME@RECORD` values and initial angles do not apply: a validation
      record's initial state is its own, as for any experiment).
    - `progress`: a stream for one line per step (None: silent).

    **Returns:** a `Fit`, whose `result` is JSON-ready data (docs/identification.md):
    estimates, standard errors, 95 % intervals, correlation, covariance, the
    Jacobian's singular values, warnings, fit quality per record and channel with
    its checks (`quality`), the validation records' fit and the optimiser's history.
    """
    require_x64("identify")
    t0 = time.perf_counter()
    if isinstance(free, str):
        free = [s.strip() for s in free.split(",") if s.strip()]
    if not free:
        raise ParameterError("no free parameter; name at least one (e.g. --free L1,K,B)")
    exps = [r if isinstance(r, Experiment) else experiment(r, channels=channels, duration=duration) for r in records]
    if not exps:
        raise ParameterError("no record to fit")
    vexps = [r if isinstance(r, Experiment) else experiment(r, channels=channels, duration=duration)
             for r in (validate or ())]
    names = [e.name for e in exps + vexps]
    if len(set(names)) != len(names):
        raise ParameterError("two records (fitted or validation) share a name; rename one "
                             "(records are named by their file)")
    if not (isinstance(starts, int) and starts >= 1):
        raise ParameterError(f"starts must be a whole number of at least 1, got {starts!r}")
    explicit = dict(start or {})
    fparams, targets = _parse_free(list(free), exps, start)
    for name in profile or ():
        if name not in [f.name for f in fparams]:
            raise ParameterError(f"profile {name!r}: not a free parameter (free: {', '.join(f.name for f in fparams)})")
        if len(fparams) < 2:
            raise ParameterError(f"profile {name!r}: a profile refits the other free parameters; free at least two")
    data_report, data_values = {}, None
    if start_from_data:
        data_report, first, data_values = _data_start(exps, fparams, targets, explicit)
        fparams = [dataclasses.replace(f, start=float(v)) for f, v in zip(fparams, first)]
    residual, args, groups = _build_residual(exps, fparams, targets)
    if progress is not None:
        m = sum(e.data.size for e in exps)
        print(f"identify: {len(fparams)} free parameters, {len(exps)} records, {m} residuals", file=progress)
    longest = max(float(e.ts[-1] - e.ts[0]) for e in exps)
    fastest, slowest = _mode_range(exps, [f.start for f in fparams], fparams, targets)
    if horizons is None:
        windows = model_horizons(fastest, longest, min(float(np.median(np.diff(e.ts))) for e in exps))
    else:
        windows = [h for h in horizons if h < longest] if horizons else []
    stages = [(args, jnp.asarray(h), solver) for h in windows] + [(args, jnp.asarray(np.inf), solver)]
    start_points, start_kinds = _start_points(exps, fparams, targets, data_values, starts, seed)
    # model parameters stay within their plausible ranges (a log-scaled one the early windows
    # do not inform would otherwise drift onto a plateau near 0); biases and angles are free
    search_bounds = [_bounds(_at_record_value(f, t, exps[0].params), t, exps[0].params) if t.kind == "param"
                     else (-math.inf, math.inf) for f, t in zip(fparams, targets)]
    shared = sum(1 for h in windows if h < SHARED_PERIODS / slowest) + 1 if slowest > 0 else len(windows)
    shared = min(shared, len(windows))
    if shared == 0 and len(start_points) > 1:
        # no window to share (records shorter than the first, or horizons=()): the starts share a
        # first pass over the full records on the windows' iteration budget, then the best go on
        stages = [stages[-1]] + stages
        shared = 1
    coarse = eqx.tree_at(lambda s: (s.rtol, s.atol), solver, (JACOBIAN_RTOL, JACOBIAN_ATOL))
    key = ("identify", tuple((f.name, f.unit, f.transform, f.scale, f.to_si) for f in fparams), tuple(targets), tuple(map(tuple, groups)),
           tuple((e.name, e.channels, e.frames) for e in exps),
           (solver.solver, solver.max_steps, solver.adjoint))
    try:
        u_opt, fn, history, converged, steps, J, r, table = least_squares(
            residual, fparams, stages, max_steps=max_steps, cache_key=key,
            coarse=lambda stage: (stage[0], stage[1], coarse), progress=progress,
            starts=start_points, shared_stages=shared, keep=KEEP_STARTS, bounds=search_bounds,
        )
    except FloatingPointError as err:
        raise FitError(f"{err} (every one of the {len(start_points)} starts failed)") from None
    for entry, kind in zip(table, start_kinds):
        entry["kind"] = kind
    report = uncertainty(J, r, u_opt, fparams)
    if not np.all(np.isfinite(r)):
        raise FitError(
            "the model fails to solve at the fitted parameters; fix the parameters that diverged "
            "or start closer (see the optimiser's history)"
        )
    if not converged:
        report["warnings"].append(
            f"the optimiser stopped after {steps} steps without converging; raise --max-steps or start closer"
        )
    at_bound = [(f, lo, hi) for f, (lo, hi), ui in zip(fparams, search_bounds, np.asarray(u_opt))
                if min(abs(ui - f.to_internal(lo)), abs(ui - f.to_internal(hi))) < BOUND_TOLERANCE]
    if at_bound:
        report["warnings"].append(
            "stopped at the bound of the plausible range: " + ", ".join(
                f"{f.name} {float(f.from_internal(f.to_internal(lo if abs(u_opt[fparams.index(f)] - f.to_internal(lo)) < BOUND_TOLERANCE else hi))):.4g} "
                f"{f.unit} (range [{lo:.4g}, {hi:.4g}])" for f, lo, hi in at_bound)
            + "; the records may want a value outside it: check the value's unit and the fixed parameters, "
            "or give a --start inside the range")
    profiles = {}
    s2 = report["residual_variance"] or 1.0
    for name in profile or ():
        j = [f.name for f in fparams].index(name) if name in [f.name for f in fparams] else None
        cov_row = report["covariance"]["internal"][j] if j is not None else None
        se_int = math.sqrt(cov_row[j]) if cov_row is not None and cov_row[j] is not None and cov_row[j] > 0 else None
        profiles[name] = profile_likelihood(residual, fparams, stages[-1], np.asarray(u_opt), float(r @ r), s2, name,
                                            se_int, key=key, coarse=coarse, progress=progress)
        report["warnings"] += [f"profile {name}: {note}" for note in profiles[name]["notes"]]
    cost0 = history[0]["cost"] if history else None
    errors = _residual_blocks(exps, groups, r)
    quality = assess(exps, errors, report["residual_variance"], report["dof"])
    values = [report["estimates"][f.name]["value"] for f in fparams]
    predicted, vreport, vwarnings = _validate(vexps, values, fparams, targets, solver)
    validity, infeasible = _fitted_validity(exps, values, fparams, targets, solver)
    quality["warnings"] += infeasible
    shared_free = {t.key for t in targets if t.kind == "param" and t.record is None}
    record_warnings = [w for e in exps for w in omission_warnings(e.omissions, shared_free)] + [
        w for e in vexps for w in omission_warnings(e.omissions)]
    report["warnings"] = record_warnings + report["warnings"] + quality["warnings"] + vwarnings
    presets = sorted({p for e in exps if (p := e.omissions.get("preset")) is not None})
    result = {
        "schema_version": SCHEMA_VERSION,
        "kind": "mtaps-jax identification",
        "preset": presets[0] if len(presets) == 1 else None,
        "records": [
            {"name": e.name, "samples": int(e.ts.shape[0]), "duration_s": float(e.ts[-1] - e.ts[0]),
             "channels": list(e.channels), "frames": list(e.frames)}
            for e in exps
        ],
        "free": [f.name for f in fparams],
        **report,
        "fit": _fit_quality(exps, errors),
        "quality": quality,
        "validity": validity,
        "validation": {"records": vreport, "warnings": vwarnings},
        "start_from_data": data_report or None,
        "profile": profiles or None,
        "starts": _starts_summary(table, fparams, report["cost"]),
        "optimizer": {
            "method": "Levenberg-Marquardt (Marquardt scaling, Nielsen damping), jacfwd through diffrax",
            "converged": converged,
            "steps": steps,
            "max_steps": max_steps,
            "horizons_s": [round(float(h), 4) for h in windows],
            "horizons_from": "model" if horizons is None else "given",
            "fastest_mode_hz": round(fastest, 4),
            "slowest_mode_hz": round(slowest, 4),
            "shared_stages": shared if len(start_points) > 1 else 0,
            "start_cost": cost0,
            "history": history,
        },
        "solver": {"name": solver.solver, "rtol": float(solver.rtol), "atol": float(solver.atol)},
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
    fitted = {e.name: e.data + errors[e.name] for e in exps}
    return Fit(result, tuple(exps), fitted, tuple(vexps), predicted)
