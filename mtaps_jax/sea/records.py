"""Records: measured or synthetic time series of the rig, read and checked.

A record is a CSV file with one header line of `name [unit]` columns and a JSON
metadata sidecar `<file>.json` (docs/data.md). `mtaps simulate --csv` writes valid
records. Reading converts every angle to radians and checks the file before anything
is fitted: each problem is a `ParameterError` naming the file, the line or the column.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import NoReturn, TypeGuard

import numpy as np
from scipy.interpolate import make_lsq_spline

from .._errors import ParameterError
from .motion import sampled

ANGLE_UNITS = {"deg": math.pi / 180.0, "rad": 1.0}
RATE_UNITS = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
UNITS = {**ANGLE_UNITS, **RATE_UNITS, "s": 1.0, "N": 1.0, "m": 1.0}
REQUIRED = ("time", "roll", "pitch")
"""Columns every record needs; at least one swing angle is needed as well."""
SWING = ("theta1", "psi1", "theta2", "psi2")
MIN_SAMPLES = 10
MAX_GAP_FACTOR = 5.0
"""A record's largest time step may be at most this times its median one: a longer
gap is a hole, which the record's spline would fill with invented motion (a 60 s hole
in a 2 deg record once read as 14 deg of significant roll)."""
RATE_RTOL = 0.01
"""How far the sidecar's `sampling_rate_Hz` may lie from the samples' own (one over
their median spacing), relative."""
EXCITATION_KNOT_SPACING_S = 0.1
"""Knot spacing of the smoothed excitation (`Record.ship_motion`): resolves platform
and ship motion up to ~5 Hz (their content lies below 1 Hz) and averages the samples
between knots."""
_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*\[([^\]]+)\]\s*$")


@dataclasses.dataclass(frozen=True)
class Record:
    """A checked record: SI values (angles in rad) keyed by column name."""

    path: Path
    time: np.ndarray  # (n,) s, strictly increasing
    channels: dict  # name -> (n,) values in SI units (rad, rad/s, N, m)
    units: dict  # name -> the unit declared in the file
    metadata: dict

    def __getitem__(self, name) -> np.ndarray:
        return self.channels[name]

    @property
    def swing(self) -> tuple[str, ...]:
        """The swing angles the record measures, in the order (theta1, psi1, theta2, psi2)."""
        return tuple(a for a in SWING if a in self.channels)

    def ship_motion(self, knot_spacing: float | None = EXCITATION_KNOT_SPACING_S):
        """The platform's measured roll, pitch (and heave) as a `SampledMotion`, the
        excitation of a fit.

        The pendulum is driven by the platform's angular acceleration, the second
        derivative of the record: an interpolating spline through 100 Hz samples
        turns even the CSV's rounding (1e-7 rad) into ~1e-2 rad/s^2 of acceleration
        noise, and forces the solver into a step per sample. So a record sampled
        faster than `knot_spacing` is first smoothed by a least-squares cubic spline
        with knots every `knot_spacing` s (scipy's make_lsq_spline), and the motion is
        the natural spline through that smooth curve at its knots. `None`, or a record
        sampled at `knot_spacing` or slower, interpolates the samples themselves.
        """
        t = self.time
        axes = [self["roll"], self["pitch"], self.channels.get("heave", np.zeros_like(t))]
        dt = float(np.median(np.diff(t)))
        if knot_spacing is not None and knot_spacing > 2 * dt and t[-1] - t[0] > 4 * knot_spacing:
            n = max(int(round((t[-1] - t[0]) / knot_spacing)), 4)
            knots = np.linspace(t[0], t[-1], n + 1)
            full = np.r_[[t[0]] * 3, knots, [t[-1]] * 3]
            try:
                axes = [make_lsq_spline(t, y, full, k=3)(knots) for y in axes]
            except (ValueError, np.linalg.LinAlgError) as err:
                raise ParameterError(
                    f"{self.path}: cannot smooth the platform angles on {knot_spacing:g} s knots ({err}); "
                    "pass knot_spacing=None to interpolate the samples"
                ) from None
            t = knots
        return sampled(t, *axes)


def _fail(path, where, what) -> NoReturn:
    raise ParameterError(f"{path}: {where}: {what}")


def read_record(path, *, motion_only: bool = False) -> Record:
    """Read and check a record CSV and its sidecar `<path>.json`.

    `motion_only`: a record of the ship's motion alone (`--sea-record`): no swing angle
    is needed, and the sidecar is optional."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: no such record file")
    meta_path = path.with_name(path.name + ".json")
    if not meta_path.is_file() and not motion_only:
        raise ParameterError(f"{path}: its metadata sidecar {meta_path.name} is missing (docs/data.md)")
    try:
        metadata = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ParameterError(f"{meta_path}: not valid JSON ({err})") from None
    check_metadata(metadata, meta_path)
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as err:
        raise ParameterError(f"{path}: not a text CSV file ({err})") from None
    if not lines:
        raise ParameterError(f"{path}: empty file")
    names, units = [], {}
    for k, cell in enumerate(lines[0].split(",")):
        match = _HEADER.match(cell)
        if not match:
            _fail(path, f"line 1, column {k + 1}", f"header {cell.strip()!r} is not `name [unit]`; declare every unit")
        name, unit = match.group(1), match.group(2).strip()
        if unit not in UNITS:
            _fail(path, f"line 1, column {k + 1}", f"unknown unit {unit!r} for {name}; use one of {sorted(UNITS)}")
        if name in units:
            _fail(path, f"line 1, column {k + 1}", f"column {name} appears twice")
        names.append(name)
        units[name] = unit
    for name in REQUIRED:
        if name not in units:
            _fail(path, "line 1", f"missing column {name!r} (needed: {', '.join(REQUIRED)} and a swing angle)")
    if not motion_only and not any(a in units for a in SWING):
        _fail(path, "line 1", f"no swing angle column; give at least one of {', '.join(SWING)}")
    if units["time"] != "s":
        _fail(path, "line 1", f"time must be in s, got {units['time']}")
    if "heave" in units and units["heave"] != "m":
        _fail(path, "line 1", f"heave must be in m, got {units['heave']}")
    for a in ("roll", "pitch", *SWING):
        if a in units and units[a] not in ANGLE_UNITS:
            _fail(path, "line 1", f"{a} must be an angle (deg or rad), got {units[a]}")
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(names):
            _fail(path, f"line {i}", f"{len(cells)} values for {len(names)} columns")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            _fail(path, f"line {i}", f"{bad.strip()!r} is not a number")
    data = np.array(rows, dtype=float).reshape(-1, len(names))
    if data.shape[0] < MIN_SAMPLES:
        _fail(path, "data", f"{data.shape[0]} samples; a record needs at least {MIN_SAMPLES}")
    finite = np.isfinite(data)
    if not finite.all():
        i, k = map(int, np.argwhere(~finite)[0])
        _fail(path, f"line {i + 2}, column {names[k]}", "NaN or infinite value (gaps are not allowed; trim or interpolate)")
    t = data[:, names.index("time")]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        _fail(path, f"line {i + 3}", f"time {t[i + 1]:g} s does not increase (previous {t[i]:g} s)")
    h = float(np.median(dt))
    if np.max(dt) > MAX_GAP_FACTOR * h:
        i = int(np.argmax(dt))
        _fail(path, f"line {i + 3}", f"a gap of {dt[i]:.3g} s after t = {t[i]:g} s, where the samples are {h:.3g} s "
              "apart: the spline would invent the motion there; give the missing samples, or trim the record to "
              "one side of the gap")
    stated = metadata.get("sampling_rate_Hz")
    if (isinstance(stated, (int, float)) and not isinstance(stated, bool) and math.isfinite(stated) and stated > 0
            and abs(1.0 / h - stated) > RATE_RTOL * stated):
        _fail(meta_path, "sampling_rate_Hz", f"states {stated:g} Hz, but {path.name}'s samples are {1.0 / h:.4g} Hz "
              "apart (their median spacing); correct the sidecar or the time column")
    unknown = sorted(set(metadata.get("noise") or {}) - set(names))
    if unknown:
        _fail(meta_path, "noise", f"no column {', '.join(unknown)} in {path.name}; give the noise of its columns "
              f"({', '.join(n for n in names if n != 'time')})")
    channels = {n: data[:, k] * UNITS[units[n]] for k, n in enumerate(names) if n != "time"}
    return Record(path, t, channels, units, metadata)


METADATA_FIELDS = {
    "preset": (str, "a preset's name"),
    "control": (str, "a control's name"),
    "control_law": (str, "smooth or exact"),
    "clamp": (str, "joint or rigid"),
    "parameters": (dict, "an object {name: {value, unit}}"),
    "noise": (dict, "an object {column: standard deviation in the column's unit}"),
    "initial_state_deg": (dict, "an object {angle: deg}"),
    "frames": (dict, "an object {columns: frame}"),
}
"""The sidecar fields the package reads, each with its JSON type (docs/data.md)."""


def _number(v) -> TypeGuard[int | float]:
    """A JSON value that is a finite number (not a boolean): a sidecar's field read as
    it is, where `_schema.number` reads a number typed as text."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_metadata(metadata, meta_path) -> None:
    """Raise `ParameterError` naming the sidecar and the field whose form is wrong: the
    sidecar must be an object, each field of `METADATA_FIELDS` of its type, `noise`
    positive numbers, `initial_state_deg` finite angles of the swing, `frames` text."""
    if not isinstance(metadata, dict):
        raise ParameterError(f"{meta_path}: must be a JSON object {{field: value}}, got {type(metadata).__name__}")
    for key, (kind, what) in METADATA_FIELDS.items():
        if key in metadata and metadata[key] is not None and not isinstance(metadata[key], kind):
            _fail(meta_path, key, f"must be {what}, got {metadata[key]!r}")
    for c, v in (metadata.get("noise") or {}).items():
        if not (_number(v) and v > 0):
            _fail(meta_path, f"noise.{c}", f"must be a positive number (the column's unit), got {v!r}")
    for a, v in (metadata.get("initial_state_deg") or {}).items():
        if a not in SWING:
            _fail(meta_path, f"initial_state_deg.{a}", f"unknown angle; use {', '.join(SWING)}")
        if not _number(v):
            _fail(meta_path, f"initial_state_deg.{a}", f"must be a finite number of deg, got {v!r}")
    for k, v in (metadata.get("frames") or {}).items():
        if not isinstance(v, str):
            _fail(meta_path, f"frames.{k}", f"must be text naming the frame, got {v!r}")


def _is_float(text) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
