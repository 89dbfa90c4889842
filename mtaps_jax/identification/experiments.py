"""Records prepared for a fit: each record (docs/data.md) becomes an `Experiment`:
the rig's parameters from its metadata (and what the sidecar leaves to the preset),
its measured platform angles as the excitation, its initial state, the channels to
fit and their noise (stated, or estimated from the record)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .._errors import ParameterError
from ..analysis.linear import modes
from ..model.params import LINE_NAMES, PARAMETERS, WINCH_NAMES, Params, check_params, set_param
from ..model.presets import PRESETS, preset, with_control, with_sea
from ..sea.records import SWING, UNITS, Record, read_record
from .starts import (
    excitation_frequencies,
    initial_samples,
    initial_state,
    merge_peaks,
    spectral_peaks,
)

TENSIONS = tuple(f"tension_{n}" for n in LINE_NAMES)
FITTABLE = SWING + TENSIONS + ("cable_tension",)
"""Channels a fit can use: the four swing angles, the taglines' tensions, the hoist
cable's tension."""
NOISE_FLOOR = 1e-9
"""Smallest accepted noise (SI units): a noise-free record (a simulation written to
CSV) still gets finite weights; its residual variance then sets the error bars."""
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
    """How y0 was set, per angle (`_initial_state`): `source` of the angle and
    `rate_source` of its rate (metadata, a rate column, the first window, the cable's
    under the rigid clamp) and, from the first window, the estimate's standard errors
    and the rate's test (`identification.starts.InitialEstimate.to_json`, deg and deg/s)."""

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
    peaks = _record_peaks(rec)
    y0, initial = _initial_state(rec, peaks, params.rigid_clamp)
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
        warnings=tuple(omission_warnings(omissions) + rig_warnings(rec, params, peaks)
                       + tension_warnings(rec, params)),
        omissions=omissions,
        peaks=tuple(peaks),
        initial=initial,
    )


def _initial_state(rec: Record, peaks, rigid: bool) -> tuple[np.ndarray, dict]:
    """The record's initial state y0 (8,) (rad, rad/s) and how each entry was set: the
    sidecar's `initial_state_deg` for an angle it names (its rate then 0: a rig started
    at rest), a `<angle>_dot` column's first sample for a rate, else the first window's
    regression (`identification.starts.initial_state`: two periods of the fastest peak,
    the rate kept only where its Bonferroni-corrected test over the record's estimated
    rates rejects zero). Under the rigid clamp the SBP's angles and rates are the
    cable's."""
    meta = rec.metadata
    init = meta.get("initial_state_deg")
    init = init if isinstance(init, dict) else {}
    fastest = max((p.frequency_hz for p in peaks), default=0.0)
    n0 = min(initial_samples(float(np.median(np.diff(rec.time))), fastest), rec.time.size)
    own = [a for a in SWING if not (rigid and SWING.index(a) >= 2)]
    tests = sum(1 for a in own if a not in init and a in rec.channels and f"{a}_dot" not in rec.channels)
    modes = [p.frequency_hz for p in peaks]
    y0, initial = np.zeros(8), {}
    for i, a in enumerate(SWING):
        if a not in own:
            continue
        entry: dict = {}
        if a in init:
            y0[i] = math.radians(float(init[a]))
            entry.update(source="metadata", rate_source="metadata (at rest)")
        elif a in rec.channels:
            est = initial_state(rec.time[:n0], rec[a][:n0], modes_hz=modes, tests=max(tests, 1))
            y0[i] = est.angle
            entry.update(source=f"first {est.samples} samples", angle_se_deg=math.degrees(est.angle_se))
            if f"{a}_dot" not in rec.channels:
                y0[4 + i] = est.rate
                entry.update(rate_source=f"first {est.samples} samples", **est.to_json())
        else:
            entry.update(source="no column (0)", rate_source="no column (0)")
        if f"{a}_dot" in rec.channels:
            y0[4 + i] = rec[f"{a}_dot"][0]
            entry["rate_source"] = f"column {a}_dot"
        initial[a] = entry
    if rigid:  # the SBP follows the cable
        y0[2:4], y0[6:8] = y0[0:2], y0[4:6]
        for a, b in (("theta2", "theta1"), ("psi2", "psi1")):
            initial[a] = {"source": f"{b} (rigid clamp)", "rate_source": f"{b}'s rate (rigid clamp)"}
    return y0, initial


RIG_MODE_FACTOR = 1.4
"""A record's strongest swing peak further than this (a frequency ratio) from every
oscillating mode of the rig its sidecar describes is not that rig's response: the
prototype's and the full-scale's uncontrolled pendulums lie 1.6x apart (0.38 and
0.24 Hz), an L1 30 % off moves its pendulum by 1.14x, and the data's start
(`identification.starts`) reads the pendulum from the record itself."""


def _nearest_mode_ratio(params: Params, frequency_hz: float) -> tuple[float, float]:
    """(ratio, Hz): the oscillating linear mode of `params` nearest `frequency_hz`, and
    max(f / f_mode, f_mode / f)."""
    md = modes(params)
    assert not isinstance(md, list)  # one parameter set
    osc = md.frequency_hz[np.abs(np.imag(md.eigenvalues)) > 0]
    if osc.size == 0:
        return math.inf, math.nan
    ratio = np.maximum(frequency_hz / osc, osc / frequency_hz)
    i = int(np.argmin(ratio))
    return float(ratio[i]), float(osc[i])


def rig_warnings(rec: Record, params: Params, peaks) -> list[str]:
    """A warning where a free swing's strongest peak (the platform still) is none of the
    modes of the rig its sidecar describes (`RIG_MODE_FACTOR`): a sidecar naming the
    wrong preset or control, or a rig's parameters far from its own. Names the other
    preset whose modes fit the peak, where one does."""
    swing = [p for p in peaks if p.channel in SWING]
    moving = [c for c in ("roll", "pitch", "heave") if c in rec.channels and np.ptp(rec[c]) > 0]
    if not swing or moving:  # a forced response's peaks are the platform's as much as the rig's
        return []
    f = swing[0].frequency_hz
    ratio, near = _nearest_mode_ratio(params, f)
    if ratio <= RIG_MODE_FACTOR:
        return []
    meta = rec.metadata
    name, control = meta.get("preset"), meta.get("control") or "none"
    others = []
    for other in PRESETS:
        if other != name:
            q = dataclasses.replace(preset(other, "calm", control), rigid_clamp=params.rigid_clamp)
            r, fo = _nearest_mode_ratio(q, f)
            if r <= RIG_MODE_FACTOR:
                others.append(f"the {other} preset's {fo:.3g} Hz mode fits it")
    hint = "; " + ", ".join(others) if others else ""
    return [f"{rec.path.name}: its strongest swing peak, {f:.3g} Hz ({swing[0].channel}), is {ratio:.2g} times from "
            f"the nearest mode of the rig its sidecar describes ({near:.3g} Hz: the {name} preset, control "
            f"{control}, with the sidecar's parameters){hint}; check the sidecar's preset, control and parameters "
            f"(docs/data.md)"]


TENSION_BAND_FACTOR = 2.0
"""A controlled record's line whose median tension lies further than this factor below
its rig's band's lower end or above its upper end is not that rig's: the tension law
commands within the band and the winch follows it (the prototype's band, 1.5 to 52 N,
and the full-scale's lie 64 times apart, the payloads' weights' Froude ratio)."""


def tension_warnings(rec: Record, params: Params) -> list[str]:
    """A warning where a controlled record's tagline tensions lie outside the band of
    the rig its sidecar describes by more than `TENSION_BAND_FACTOR` (a sidecar naming
    the wrong preset, or tensions in another unit), naming the preset whose band holds
    them, where one does. Forced or free, a controlled rig's tensions stay in its band,
    so the check holds where the modes' (`rig_warnings`) cannot."""
    lines = [(k, c) for k, c in enumerate(TENSIONS) if c in rec.channels]
    if not lines or not float(params.taglines.enabled) > 0:
        return []
    med = {c: float(np.median(rec[c])) for _, c in lines}

    def outside(p: Params) -> list[str]:
        lo, hi = (np.asarray(b, dtype=float) for b in p.taglines.band)
        return [c for k, c in lines if not lo[k] / TENSION_BAND_FACTOR <= med[c] <= hi[k] * TENSION_BAND_FACTOR]

    bad = outside(params)
    if not bad:
        return []
    meta = rec.metadata
    name, control = meta.get("preset"), meta.get("control") or "mtaps"
    others = [o for o in PRESETS if o != name and not outside(preset(o, "calm", control))]
    lo, hi = (np.asarray(b, dtype=float) for b in params.taglines.band)
    k = TENSIONS.index(bad[0])
    hint = f"; the {', '.join(others)} preset's band holds them" if others else ""
    return [f"{rec.path.name}: its {', '.join(bad)} median {med[bad[0]]:.4g} N lies outside the band "
            f"{lo[k]:.4g} to {hi[k]:.4g} N of the rig its sidecar describes (the {name} preset, with the sidecar's "
            f"parameters) by more than {TENSION_BAND_FACTOR:g} times{hint}; check the sidecar's preset and the "
            "tensions' unit (docs/data.md)"]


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
