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
RMS per channel, whiteness) is checked by `_quality.assess`; records left out of the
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

from ._estimate import FreeParameter, least_squares, uncertainty
from ._quality import MAX_RMS_SIGMA, assess, channel_fit
from ._params import LINE_NAMES, PARAMETERS, ParameterError, Params, check_params, set_param
from ._records import SWING, UNITS, Record, read_record
from ._simulate import SolverConfig, simulate

SCHEMA_VERSION = 2
"""2: `residual_variance` is the reduced chi-square cost / dof for every fit (in 1 it
was fixed at 1 where sigma was stated); `quality`, `validity`, `validation`,
`covariance` and `provenance` added."""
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
"""Windows of the growing-horizon continuation (s): each doubles the last, so that
the phase error a stage inherits stays a fraction of a swing period."""
PARAM_SCALES = {"m": 0.1, "deg": 1.0, "N": 1.0}
"""Scale of a signed parameter's internal coordinate (value / scale), by unit."""
SINGLE_CENTRE = {"roll_axis_z": 0.0, "pitch_axis_z": 0.0}
"""The axes of a record whose `parameters` name every parameter but the two axes: a
whole table written before the model had them (docs/data.md)."""
FITTED_PRESET_VALUES = {"prototype": ("roll_axis_z", "pitch_axis_z", "K", "joint_stiffness")}
"""Per preset, the parameters whose preset values were fitted (to the paper's Table 2,
docs/presets.md) rather than taken from the rig: a record's `parameters` table that
leaves one out gets the fit's value, which is worth a warning."""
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


def _metadata_params(record: Record) -> tuple[Params, list[str]]:
    """The record's model parameters, and the warnings its metadata draws."""
    from ._presets import PRESETS, preset, with_control, with_sea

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
    single_centre = set(PARAMETERS) - set(given) == set(SINGLE_CENTRE)
    if single_centre:
        # A whole parameter table (every parameter but the axes, as `mtaps simulate --csv`
        # writes it) from before the model had roll and pitch axes of their own describes
        # the paper's single rotation centre.
        for key, value in SINGLE_CENTRE.items():
            p = set_param(p, key, value)
    warnings = []
    omitted = [k for k in FITTED_PRESET_VALUES.get(name, ())
               if k not in given and not (single_centre and k in SINGLE_CENTRE)]
    if omitted:
        values = ", ".join(
            f"{k} {PARAMETERS[k].to_edge(float(PARAMETERS[k].get(p))):g} {PARAMETERS[k].unit}" for k in omitted)
        warnings.append(
            f"{path.name}.json: its parameters leave out {', '.join(omitted)}; the {name} preset's values, "
            f"fitted to the paper's Table 2 rather than measured on a rig, are used ({values}; docs/presets.md); "
            "give the rig's values in `parameters`, or free them"
        )
    law = meta.get("control_law", "smooth")
    clamp = meta.get("clamp", "joint")
    if law not in ("smooth", "exact") or clamp not in ("joint", "rigid"):
        raise ParameterError(f"{path}.json: control_law must be smooth or exact and clamp joint or rigid")
    p = dataclasses.replace(p, smooth=law == "smooth", rigid_clamp=clamp == "rigid")
    p = with_control(p, control or "none")
    p = with_sea(p, record.ship_motion())
    try:
        return check_params(p), warnings
    except ParameterError as err:
        raise ParameterError(f"{path}.json: {err}") from None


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
    params, warnings = _metadata_params(rec)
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
    y0 = np.zeros(8)
    init = meta.get("initial_state_deg")
    for i, a in enumerate(SWING):
        if isinstance(init, dict) and a in init:
            y0[i] = math.radians(float(init[a]))
        elif a in rec.channels:
            y0[i] = rec[a][0]
        if f"{a}_dot" in rec.channels:
            y0[4 + i] = rec[f"{a}_dot"][0]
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
        warnings=tuple(warnings),
    )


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
    from ._kinematics import _rz, direction, rotation_matrix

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
    """`_quality.channel_fit` per record: RMS residual (edge units), sigma and its
    source, RMS / sigma and the normalised fit."""
    return {e.name: channel_fit(e, errors[e.name]) for e in experiments}


@functools.cache
def _predict_jit(channels, frames):
    """`predict` jitted per channel layout (the parameters, times and solver traced)."""
    return jax.jit(lambda p, ts, y0, solver: predict(p, ts, y0, channels, frames, solver))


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
    from ._metrics import validity

    return jax.jit(lambda p, ts, y0, solver: validity(p, simulate(p, ts, y0, solver=solver)))


def _fitted_validity(experiments, values, free, targets, solver) -> tuple[dict, list[str]]:
    """The model's limits of validity (`_metrics.validity`) over each fitted record at
    the estimates, on the metrics' grid: a fit whose model goes slack, swings past
    60 deg or carries a line past its outlet is infeasible, and says so."""
    from ._metrics import metric_rate, metric_times, validity_warnings

    report, warnings = {}, []
    for e in experiments:
        params, y0 = _fitted_run(e, values, free, targets)
        rate, _ = metric_rate(params)
        span = float(e.ts[-1] - e.ts[0])
        ts = jnp.asarray(np.asarray(metric_times(span, rate)) + float(e.ts[0]))
        v = jax.tree_util.tree_map(np.asarray, _validity_jit()(params, ts, jnp.asarray(y0), solver))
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
            raise ParameterError(f"validation record {e.name}: the model fails to solve with the fitted parameters")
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
    horizons=HORIZONS_S,
    solver: SolverConfig = FIT_SOLVER,
    validate=(),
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
      from the last one's optimum, before the full records (`HORIZONS_S`). A swing
      record is a poor least-squares landscape over its full length: 30 % off in
      the cable length puts a free swing whole cycles out of phase within a minute,
      in a valley of local minima; over its first seconds the phase error is small.
      `()` fits the full records at once.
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
    fparams, targets = _parse_free(list(free), exps, start)
    residual, args, groups = _build_residual(exps, fparams, targets)
    if progress is not None:
        m = sum(e.data.size for e in exps)
        print(f"identify: {len(fparams)} free parameters, {len(exps)} records, {m} residuals", file=progress)
    longest = max(float(e.ts[-1] - e.ts[0]) for e in exps)
    windows = [h for h in horizons if h < longest] if horizons else []
    stages = [(args, jnp.asarray(h), solver) for h in windows] + [(args, jnp.asarray(np.inf), solver)]
    coarse = eqx.tree_at(lambda s: (s.rtol, s.atol), solver, (JACOBIAN_RTOL, JACOBIAN_ATOL))
    key = ("identify", tuple((f.name, f.unit, f.transform, f.scale, f.to_si) for f in fparams), tuple(targets), tuple(map(tuple, groups)),
           tuple((e.name, e.channels, e.frames) for e in exps),
           (solver.solver, solver.max_steps, solver.adjoint))
    u_opt, fn, history, converged, steps, J, r = least_squares(
        residual, fparams, stages, max_steps=max_steps, cache_key=key,
        coarse=lambda stage: (stage[0], stage[1], coarse), progress=progress
    )
    report = uncertainty(J, r, u_opt, fparams)
    if not np.all(np.isfinite(r)):
        raise ParameterError(
            "the model fails to solve at the fitted parameters; fix the parameters that diverged "
            "or start closer (see the optimiser's history)"
        )
    if not converged:
        report["warnings"].append(
            f"the optimiser stopped after {steps} steps without converging; raise --max-steps or start closer"
        )
    cost0 = history[0]["cost"] if history else None
    errors = _residual_blocks(exps, groups, r)
    quality = assess(exps, errors, report["residual_variance"], report["dof"])
    values = [report["estimates"][f.name]["value"] for f in fparams]
    predicted, vreport, vwarnings = _validate(vexps, values, fparams, targets, solver)
    validity, infeasible = _fitted_validity(exps, values, fparams, targets, solver)
    quality["warnings"] += infeasible
    record_warnings = [w for e in exps + vexps for w in e.warnings]
    report["warnings"] = record_warnings + report["warnings"] + quality["warnings"] + vwarnings
    result = {
        "schema_version": SCHEMA_VERSION,
        "kind": "mtaps-jax identification",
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
        "optimizer": {
            "method": "Levenberg-Marquardt (Marquardt scaling, Nielsen damping), jacfwd through diffrax",
            "converged": converged,
            "steps": steps,
            "max_steps": max_steps,
            "horizons_s": windows,
            "start_cost": cost0,
            "history": history,
        },
        "solver": {"name": solver.solver, "rtol": float(solver.rtol), "atol": float(solver.atol)},
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
    fitted = {e.name: e.data + errors[e.name] for e in exps}
    return Fit(result, tuple(exps), fitted, tuple(vexps), predicted)
