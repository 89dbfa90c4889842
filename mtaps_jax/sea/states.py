"""Sea states as data: regular, irregular and recorded seas, parsed from their
command-line specs and made into the ship motion a run takes.

- `Regular`: sums of sinusoids per axis (the paper's named seas, `sine:` specs);
- `Irregular`: a JONSWAP spectrum (`sea.waves`) through the ship's RAOs (`sea.rao`), as a
  sum of seeded harmonics (`jonswap:` and `pm:` specs, `ss3-irregular`,
  `ss4-irregular`);
- `Recorded`: a measured roll, pitch (and heave) record (`--sea-record`).

A regular sea alone runs as a `ShipMotion`, exact and cheap for a few components.
Every sea also tabulates (`tabulate`) on a uniform grid as a `TabulatedMotion` (values
and exact accelerations at the knots, `sea.motion.tabulated`): the one layout, with one
array shape per grid, in which a batch mixes regular, irregular and recorded seas,
seeds, heights and headings without recompiling (`motions`). docs/seas.md states the
conventions.
"""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import numpy as np

from .._errors import ParameterError
from .._memory import check_memory
from .._resources import label
from .._schema import number
from .._xla import jit
from .motion import SampledMotion, ShipMotion, TabulatedMotion, sinusoids, tabulated
from .rao import CRANE_SHIP, BoxHull, RaoTable, read_rao_csv
from .records import read_record
from .waves import BAND, HARMONICS, Jonswap, check_harmonics, realise

SEA_TABLE_DURATION_S = 1200.0
"""Span of a tabulated sea when the run's is not given (`preset`, `sea_state`): the
irregular presets' run length, 20 min."""
MAX_KNOT_STEP_S = 0.1
"""Knot spacing of a tabulated sea at most: the spacing of a record's smoothed
excitation (`sea.records.EXCITATION_KNOT_SPACING_S`)."""
MAX_SERIES_SAMPLES = 2**22
"""Samples of a sea's series (a tabulated sea's knots, `describe`'s series) at most:
4.2 million, 350 times the 12,000 knots of a 20 min irregular sea at the finest
spacing a 2 s period needs, and 300 MB of values and derivatives. Beyond it a run is
refused before anything is allocated: a period of milliseconds or a duration of
years, not a sea a lift meets (`SEA_PLAUSIBLE`)."""
MAX_SERIES_WORK = 2e9
"""Samples times harmonics at most in one evaluation of a sea's series (`evaluate`):
2e9 complex exponentials, about half a minute; a 20 min irregular sea at full scale
takes 3e6 (12,000 knots times 256 harmonics)."""
KNOTS_PER_SHORTEST_PERIOD = 16
"""Knots per period of the fastest harmonic at least: the quintic interpolant's error
is then below (2 pi / 16)^6 / 46080 = 8e-8 of that harmonic's amplitude
(`sea.motion.TabulatedMotion`), and far below for the energetic ones. The spacing is
`MAX_KNOT_STEP_S` halved as often as that needs, so that seas of nearby periods share
one grid (one array shape: one compiled batch)."""
FROUDE_SCALE = {"full-scale": 1.0, "prototype": 4.0}
"""Each preset's scale: the prototype is the full-scale crane at 1:4 (paper)."""
IRREGULAR = {
    "ss3-irregular": dict(Hs=1.25, Tp=12.8, heading=125.0),
    "ss4-irregular": dict(Hs=2.5, Tp=12.5, heading=120.0),
}
"""The irregular presets at full scale (JONSWAP, gamma 3.3, seed 0): Hs at the top of
the WMO code's range, Tp inside the range of the sea state's modal periods, the
heading that brings the significant roll and pitch amplitudes closest to the paper's
ss3 and ss4 amplitudes on the crane ship (`CRANE_SHIP`); docs/seas.md says how close.
The prototype takes them Froude-scaled to 1:4 (Hs / 4, Tp / 2)."""
AXIS_UNITS = {"roll": "deg", "pitch": "deg", "heave": "m"}


def _deg(a, T):
    return (math.radians(a), T, 0.0)


SEAS = {
    "calm": dict(),
    "ss3": dict(roll=[_deg(4.6, 13.0)], pitch=[_deg(1.2, 8.0)]),
    "ss4": dict(roll=[_deg(6.8, 13.0)], pitch=[_deg(1.8, 7.0)]),
    # Stewart platform programmes: theta_1x = 4 sin(pi t / 3), theta_1y = 3 sin(pi t / 5) (deg)
    "stewart-fig11": dict(roll=[_deg(4.0, 6.0)], pitch=[_deg(3.0, 10.0)]),
    # Table 2: theta_1x = 6 sin(pi t / 5), theta_1y = 4 sin(pi t / 6) (deg)
    "stewart-table2": dict(roll=[_deg(6.0, 10.0)], pitch=[_deg(4.0, 12.0)]),
}
"""The paper's named regular seas: per axis, components (amplitude rad, period s, phase rad)."""


def hull(preset: str) -> BoxHull:
    """The preset's default hull: the crane ship, Froude-scaled to the preset."""
    return CRANE_SHIP.scaled(FROUDE_SCALE[preset]) if FROUDE_SCALE.get(preset, 1.0) != 1.0 else CRANE_SHIP


@dataclasses.dataclass(frozen=True)
class Regular:
    """Sinusoids per axis: tuples of (amplitude, period s, phase rad), amplitudes in rad
    (roll, pitch) or m (heave): x(t) = sum amplitude sin(2 pi t / period + phase)."""

    label: str
    roll: tuple = ()
    pitch: tuple = ()
    heave: tuple = ()

    def ship_motion(self) -> ShipMotion:
        return sinusoids(roll=self.roll, pitch=self.pitch, heave=self.heave)

    def response(self):
        """(omega (m,) rad/s, coef (3, m) complex): x_a(t) = Re sum_k coef[a, k] exp(i omega_k t)."""
        omega, coef = [], []
        for a, comps in enumerate((self.roll, self.pitch, self.heave)):
            for amp, period, phase in comps:
                c = np.zeros(3, dtype=complex)
                c[a] = amp * np.exp(1j * (phase - math.pi / 2.0))  # sin(x) = cos(x - pi/2)
                omega.append(2.0 * math.pi / period)
                coef.append(c)
        if not omega:
            return np.zeros(1), np.zeros((3, 1), dtype=complex)
        return np.array(omega), np.array(coef).T


@dataclasses.dataclass(frozen=True)
class Irregular:
    """A wave spectrum seen by the ship: `spectrum` (`sea.waves.Jonswap`), the wave
    `heading` (deg, docs/seas.md), `seed` of the phases and frequencies, `harmonics`
    and `rao` (`sea.rao.BoxHull` or `sea.rao.RaoTable`)."""

    label: str
    spectrum: Jonswap
    heading: float
    seed: int = 0
    harmonics: int = HARMONICS
    rao: BoxHull | RaoTable = CRANE_SHIP

    def waves(self):
        return realise(self.spectrum, self.seed, self.harmonics)

    def response(self):
        h = self.waves()
        H = self.rao(h.omega, self.heading)
        return h.omega, H * (h.amplitude * np.exp(1j * h.phase))[None, :]


@dataclasses.dataclass(frozen=True)
class Recorded:
    """A measured record of the ship's motion (`sea.records.Record.ship_motion`)."""

    label: str
    motion: SampledMotion



@jit
def _sampled(motion, t):
    """A motion's (`sea.motion`) angles, rates and accelerations at the times `t`: one
    compiled program, where an eager `vmap` dispatched hundreds of operations, a second
    for a 300 s record at each of the three places a run reads it."""
    return jax.vmap(motion.motion)(t)


def evaluate(sea, t):
    """Roll, pitch (rad), heave (m) and their first and second derivatives at times
    `t` (n,) s: three (3, n) arrays, from the sea's harmonics (or its record's spline)."""
    t = np.asarray(t, dtype=float)
    if isinstance(sea, Recorded):
        return tuple(np.asarray(v).T for v in _sampled(sea.motion, t))
    omega, coef = sea.response()
    check_series(sea, t.size, omega.size)
    out = np.zeros((3, 3, t.size))
    factors = [np.ones_like(omega), 1j * omega, -(omega**2)]
    for start in range(0, t.size, 4096):  # (4096, m) complex at a time
        e = np.exp(1j * np.outer(t[start:start + 4096], omega))
        for d, f in enumerate(factors):
            out[d, :, start:start + 4096] = (e @ (f * coef).T).real.T
    return out[0], out[1], out[2]


SEA_PLAUSIBLE = {
    "roll_deg": 30.0, "pitch_deg": 15.0, "vertical_acc_g": 1.0,
    "period_s": (2.0, 30.0), "steepness": (1.0 / 15.0, 1.0 / 25.0), "gamma": 7.0,
}
"""The seas a lift is planned in, at full scale (periods Froude-scaled for a preset,
`FROUDE_SCALE`; angles, accelerations and steepness are scale-free), each derived from
what the sea or the ship can do; outside, `sea_warnings` warns (docs/reliability.md,
"Plausible seas"):

- roll within 30 deg and pitch within 15 deg (a significant amplitude for an
  irregular sea): the angle up to which IMO's intact-stability code asks a ship to
  keep its righting lever growing; crane work stops at a few degrees;
- the heave's acceleration within 1 g: beyond it the deck falls faster than the
  slung load can, whose effective gravity reverses;
- motion and wave periods from 2 to 30 s: ocean waves' energy lies there (shorter:
  ripples that do not move a ship; longer: swell beyond any measured peak period);
- a spectrum's steepness 2 pi Hs / (g Tp^2) at most 1/15 for Tp <= 8 s and 1/25 for
  Tp >= 15 s, linear between (DNV-RP-C205, 3.5.5.4: steeper seas break);
- JONSWAP's peak enhancement gamma at most 7 (DNV-RP-C205, 3.5.5.5: 1 to 7)."""


def _amplitudes(sea) -> tuple[np.ndarray, np.ndarray, str]:
    """Per axis (roll, pitch, heave), the motion's amplitude and its acceleration's, and
    how they are read: the sum of the harmonics' amplitudes (the largest value a
    regular sea reaches), twice the standard deviation for an irregular one (its
    significant amplitude), the record's largest value."""
    if isinstance(sea, Recorded):
        t = np.asarray(sea.motion.times)
        x, _, xdd = evaluate(sea, t)
        return np.abs(x).max(1), np.abs(xdd).max(1), "largest"
    omega, coef = sea.response()
    a = np.abs(coef)
    if isinstance(sea, Irregular):
        return 2.0 * np.sqrt(0.5 * (a**2).sum(1)), 2.0 * np.sqrt(0.5 * ((a * omega**2) ** 2).sum(1)), "significant"
    return a.sum(1), (a * omega**2).sum(1), "amplitude"


def sea_warnings(sea, preset: str = "prototype", g: float = 9.81) -> list[str]:
    """What is implausible about `sea` for a lift of `preset` (`SEA_PLAUSIBLE`): one
    line each, naming the value and the limit; [] when nothing is."""
    lim = SEA_PLAUSIBLE
    root = math.sqrt(FROUDE_SCALE.get(preset, 1.0))  # periods scale with the root of the length scale
    lo_t, hi_t = lim["period_s"][0] / root, lim["period_s"][1] / root
    out = []
    x, acc, reading = _amplitudes(sea)
    for axis, k, limit in (("roll", 0, lim["roll_deg"]), ("pitch", 1, lim["pitch_deg"])):
        if math.degrees(x[k]) > limit:
            out.append(f"sea {sea.label!r}: {axis} {reading} {math.degrees(x[k]):.3g} deg is beyond the "
                       f"{limit:g} deg a ship in operation meets")
    if acc[2] > lim["vertical_acc_g"] * g:
        out.append(f"sea {sea.label!r}: the heave's acceleration ({reading}) {acc[2] / g:.3g} g is beyond "
                   f"{lim['vertical_acc_g']:g} g, where the deck falls faster than the load")
    periods = []
    if isinstance(sea, Regular):
        periods = [(axis, c[1]) for axis in ("roll", "pitch", "heave") for c in getattr(sea, axis)]
    elif isinstance(sea, Irregular):
        periods = [("Tp", sea.spectrum.Tp)]
    for name, T in periods:
        if not lo_t <= T <= hi_t:
            out.append(f"sea {sea.label!r}: {name} period {T:.3g} s lies outside the {lo_t:.3g} to {hi_t:.3g} s of "
                       f"ocean waves at the {preset} preset's scale")
    if isinstance(sea, Irregular):
        Hs, Tp = sea.spectrum.Hs, sea.spectrum.Tp
        steep = 2.0 * math.pi * Hs / (g * Tp**2)
        tp_full = Tp * root
        s_hi, s_lo = lim["steepness"]
        limit = s_hi if tp_full <= 8.0 else s_lo if tp_full >= 15.0 else s_hi + (s_lo - s_hi) * (tp_full - 8.0) / 7.0
        if steep > limit:
            out.append(f"sea {sea.label!r}: steepness 2 pi Hs / (g Tp^2) = {steep:.3g} is beyond the {limit:.3g} at "
                       f"which waves of this period break (DNV-RP-C205); Hs = {Hs:g} m at Tp = {Tp:g} s")
        if sea.spectrum.gamma > lim["gamma"]:
            out.append(f"sea {sea.label!r}: gamma = {sea.spectrum.gamma:g} is beyond the JONSWAP spectrum's 1 to "
                       f"{lim['gamma']:g} (DNV-RP-C205)")
        if isinstance(sea.rao, RaoTable):
            share = rao_coverage(sea)
            if share < RAO_COVERAGE:
                lo, hi = (b * sea.spectrum.peak_frequency for b in BAND)
                out.append(f"sea {sea.label!r}: the RAO table's frequencies ({sea.rao.omega[0]:.3g} to "
                           f"{sea.rao.omega[-1]:.3g} rad/s) hold {100 * share:.1f} % of the sea's wave energy; the "
                           f"ship's response outside them is taken as zero: extend the table over {lo:.3g} to "
                           f"{hi:.3g} rad/s")
    return out


RAO_COVERAGE = 0.99
"""Share of an irregular sea's wave energy (its spectrum over `BAND`) that an RAO
table's frequencies must hold; below it `sea_warnings` warns, since the table's
response is zero outside its frequencies (`RaoTable`)."""


def rao_coverage(sea) -> float:
    """The share of `sea`'s wave spectrum over `BAND` lying within its RAO table's
    frequencies (trapezoidal, 4,001 points)."""
    lo, hi = (b * sea.spectrum.peak_frequency for b in BAND)
    w = np.linspace(lo, hi, 4001)
    s = sea.spectrum(w)
    inside = (w >= sea.rao.omega[0]) & (w <= sea.rao.omega[-1])
    total = float(np.trapezoid(s, w))
    return float(np.trapezoid(np.where(inside, s, 0.0), w)) / total if total > 0 else 1.0


def check_series(sea, samples: int, harmonics: int = 1, duration: float | None = None) -> None:
    """Refuse a series of `sea` with more than `MAX_SERIES_SAMPLES` samples, or more
    than `MAX_SERIES_WORK` samples times harmonics, naming what makes it so large."""
    label = getattr(sea, "label", "sea")
    span = f" over {duration:g} s" if duration is not None else ""
    if samples > MAX_SERIES_SAMPLES:
        raise ParameterError(
            f"sea {label!r}: its series{span} needs {samples:.3g} samples (more than {MAX_SERIES_SAMPLES:.3g}); its "
            "shortest period or the duration is far outside a lift's (shorten --duration, or give the sea's periods "
            "in s: docs/seas.md)")
    if samples * harmonics > MAX_SERIES_WORK:
        raise ParameterError(
            f"sea {label!r}: {samples:.3g} samples times {harmonics:.3g} harmonics is more than {MAX_SERIES_WORK:.3g} "
            f"terms to sum; give fewer harmonics (the default {HARMONICS} resolves 20 min) or a shorter duration")


def knot_step(sea) -> float:
    """The knot spacing a sea needs, s (`KNOTS_PER_SHORTEST_PERIOD`, `MAX_KNOT_STEP_S`)."""
    if isinstance(sea, Recorded):
        return MAX_KNOT_STEP_S
    omega, _ = sea.response()
    needed = 2.0 * math.pi / (KNOTS_PER_SHORTEST_PERIOD * float(np.max(omega)))
    return MAX_KNOT_STEP_S / 2.0 ** max(0, math.ceil(math.log2(MAX_KNOT_STEP_S / needed)))


def tabulate(sea, duration: float, step: float | None = None) -> TabulatedMotion:
    """The sea on uniform knots over [0, `duration`] s, `step` s apart at most
    (default `knot_step`)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ParameterError(f"a tabulated sea needs a positive duration, got {duration:g} s")
    if isinstance(sea, Recorded):
        lo, hi = float(sea.motion.times[0]), float(sea.motion.times[-1])
        if lo > 1e-9 or hi < duration - 1e-9:
            raise ParameterError(f"{sea.label}: the record covers [{lo:g}, {hi:g}] s, not the run [0, {duration:g}] s; "
                                 "shorten the run (--duration) or give a longer record")
    n = max(3, math.ceil(duration / (step or knot_step(sea))))
    check_series(sea, n + 1, duration=duration)
    t = np.linspace(0.0, duration, n + 1)
    return tabulated(t, *evaluate(sea, t))


KNOT_BYTES = 9 * 8
"""Bytes of one knot of a tabulated sea: roll, pitch and heave, their rates and
accelerations, in float64 (`sea.motion.TabulatedMotion`)."""


def table_bytes(seas, duration: float | None = None) -> int:
    """Bytes of one sea's table as `motions(seas, duration)` makes them (one a sea, all
    on one grid; 0 where the seas run as sinusoids), from the sizes alone: what the
    commands add to their estimate of a batch's memory (`_memory.check_memory`)."""
    seas = list(seas)
    if not seas or (all(isinstance(s, Regular) for s in seas)
                    and len({max(1, *map(len, (s.roll, s.pitch, s.heave))) for s in seas}) == 1):
        return 0
    duration = SEA_TABLE_DURATION_S if duration is None else duration
    step = min(knot_step(s) for s in seas)
    return (max(3, math.ceil(duration / step)) + 1) * KNOT_BYTES


def motions(seas, duration: float | None = None) -> list:
    """The ship motions of `seas` with one pytree layout, for a batch: each regular sea's
    `ShipMotion` when every sea is regular with as many components; otherwise every
    sea tabulated on one grid over [0, `duration`] (default `SEA_TABLE_DURATION_S`) at
    the finest spacing any of them needs."""
    seas = list(seas)
    if all(isinstance(s, Regular) for s in seas):
        out = [s.ship_motion() for s in seas]
        if len({m.amplitude.shape for m in out}) == 1:
            return out
    duration = SEA_TABLE_DURATION_S if duration is None else duration
    step = min(knot_step(s) for s in seas)
    return [tabulate(s, duration, step) for s in seas]


def motion(sea, duration: float | None = None):
    """The ship motion of one sea (`motions`)."""
    return motions([sea], duration)[0]


# ---- specs --------------------------------------------------------------------------

_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SINE = re.compile(rf"^\s*({_FLOAT})\s*@\s*({_FLOAT})\s*(?:\+\s*({_FLOAT}))?\s*$")
JONSWAP_KEYS = {"Hs": "m", "Tp": "s", "gamma": "1", "heading": "deg", "seed": "integer", "harmonics": "integer",
                "rao": "an RAO table CSV"}
SPEC_HELP = ("a named sea, sine:roll=AMP@PERIOD[+PHASE];pitch=...;heave=... (deg or m, s, deg), or "
             "jonswap:Hs=M;Tp=S;heading=DEG[;gamma=G;seed=N;harmonics=N;rao=FILE.csv] (pm: for gamma = 1)")


def _entries(text: str, kind: str):
    body = text.split(":", 1)[1]
    parts = [p.strip() for p in body.split(";")]
    if not body.strip() or any(not p for p in parts):
        raise ParameterError(f"sea {text!r}: an empty entry; give {kind}:NAME=VALUE;NAME=VALUE")
    out = []
    for p in parts:
        name, eq, value = p.partition("=")
        if not eq or not name.strip() or not value.strip():
            raise ParameterError(f"sea {text!r}: entry {p!r} is not NAME=VALUE")
        out.append((name.strip(), value.strip()))
    return out


def parse_sine(text: str) -> Regular:
    """`sine:roll=4.6@13;pitch=1.2@8+90;heave=0.3@9`: amplitude (deg, or m for heave)
    @ period (s) [+ phase (deg)]; an axis may be given several times (summed)."""
    axes = {a: [] for a in AXIS_UNITS}
    for name, value in _entries(text, "sine"):
        if name not in axes:
            raise ParameterError(f"sea {text!r}: unknown axis {name!r}; use roll, pitch, heave")
        m = _SINE.match(value)
        if not m:
            raise ParameterError(f"sea {text!r}: {name}={value!r} is not AMPLITUDE@PERIOD[+PHASE] "
                                 f"({AXIS_UNITS[name]}, s, deg)")
        amp, period, phase = float(m.group(1)), float(m.group(2)), float(m.group(3) or 0.0)
        if not all(map(math.isfinite, (amp, period, phase))):
            raise ParameterError(f"sea {text!r}: {name}: values must be finite")
        if period <= 0:
            raise ParameterError(f"sea {text!r}: {name} period {period:g} s must be positive")
        axes[name].append((amp if name == "heave" else math.radians(amp), period, math.radians(phase)))
    return Regular(text, **{a: tuple(c) for a, c in axes.items()})


def parse_spectral(text: str, preset: str) -> Irregular:
    """`jonswap:Hs=1.9;Tp=8.5;heading=60;seed=3` (and `gamma`, `harmonics`, `rao`), or
    `pm:` (Pierson-Moskowitz, gamma = 1), at the preset's scale."""
    kind = text.split(":", 1)[0]
    values = {}
    for name, value in _entries(text, kind):
        if name not in JONSWAP_KEYS or (kind == "pm" and name == "gamma"):
            allowed = [k for k in JONSWAP_KEYS if not (kind == "pm" and k == "gamma")]
            raise ParameterError(f"sea {text!r}: unknown key {name!r}; use {', '.join(allowed)}")
        if name in values:
            raise ParameterError(f"sea {text!r}: {name} is given twice")
        if name == "rao":
            values[name] = value
            continue
        try:
            v = number(value, name)
        except ParameterError as err:
            raise ParameterError(f"sea {text!r}: {err} ({JONSWAP_KEYS[name]})") from None
        if JONSWAP_KEYS[name] == "integer" and (v != int(v) or v < 0):
            raise ParameterError(f"sea {text!r}: {name}={value} must be a non-negative integer")
        values[name] = v
    for name in ("Hs", "Tp", "heading"):
        if name not in values:
            raise ParameterError(f"sea {text!r}: missing {name} ({JONSWAP_KEYS[name]})")
    if not -180.0 <= values["heading"] <= 180.0:
        raise ParameterError(f"sea {text!r}: heading {values['heading']:g} deg must lie in [-180, 180]")
    try:
        spectrum = Jonswap(values["Hs"], values["Tp"], 1.0 if kind == "pm" else values.get("gamma", 3.3))
    except ParameterError as err:
        raise ParameterError(f"sea {text!r}: {str(err).removeprefix('sea: ')}") from None
    rao = read_rao_csv(values["rao"]) if "rao" in values else hull(preset)
    n = int(values.get("harmonics", HARMONICS))
    check_harmonics(n, f"sea {text!r}")
    sea = Irregular(text, spectrum, values["heading"], int(values.get("seed", 0)), n, rao)
    if isinstance(rao, RaoTable):
        rao(np.array([1.0]), sea.heading)  # the heading's check, before anything runs
    return sea


def irregular_preset(name: str, preset: str, seed: int = 0) -> Irregular:
    """`ss3-irregular` or `ss4-irregular` at the preset's scale (Froude: Hs / s, Tp / sqrt s)."""
    v = IRREGULAR[name]
    s = FROUDE_SCALE.get(preset, 1.0)
    return Irregular(name, Jonswap(v["Hs"] / s, v["Tp"] / math.sqrt(s)), v["heading"], seed, HARMONICS, hull(preset))


def parse_sea(text, preset: str = "prototype"):
    """A sea from its spec (`SPEC_HELP`) at the preset's scale; a `Sea` passes through."""
    if isinstance(text, (Regular, Irregular, Recorded)):
        return text
    spec = str(text).strip()
    if spec in SEAS:
        return Regular(spec, **{a: tuple(c) for a, c in SEAS[spec].items()})
    if spec in IRREGULAR:
        return irregular_preset(spec, preset)
    name, sep, rest = spec.partition(";")
    if sep and name.strip() in IRREGULAR:
        return _seeded_preset(spec, name.strip(), rest, preset)
    kind = spec.split(":", 1)[0] if ":" in spec else None
    if kind == "sine":
        return parse_sine(spec)
    if kind in ("jonswap", "pm"):
        return parse_spectral(spec, preset)
    raise ParameterError(f"unknown sea {spec!r}; give one of {', '.join(sorted(SEAS) + sorted(IRREGULAR))}, or "
                         f"{SPEC_HELP.removeprefix('a named sea, ')}")


def _seeded_preset(spec: str, name: str, rest: str, preset: str) -> Irregular:
    """`ss3-irregular;seed=N`: an irregular preset's realisation N (`with_seed`)."""
    key, eq, value = rest.partition("=")
    if key.strip() != "seed" or not eq:
        raise ParameterError(f"sea {spec!r}: an irregular preset takes only ;seed=N after its name")
    try:
        seed = int(value.strip())
    except ValueError:
        seed = -1
    if seed < 0:
        raise ParameterError(f"sea {spec!r}: seed={value.strip()!r} must be a non-negative integer")
    return with_seed(irregular_preset(name, preset), seed)


REALISATION_SCATTER = "14 to 18 %"
"""How much one 20 min realisation's significant roll-driven sway scatters between
seeds (standard deviation over mean; 8 seeds of `ss3-irregular` at full scale,
uncontrolled and MTAPS, docs/seas.md): quoted where a command runs one realisation."""
ENSEMBLE_SEEDS = 16
"""Realisations (seeds) `batch-eval` runs of an irregular sea by default: one
realisation scatters by `REALISATION_SCATTER` (at most 18 %), so the mean of 16 by
about 18 / 4 = 4.5 %, under the 5 % a planning figure needs."""


def seeded_label(label: str, seed: int) -> str:
    """`label` naming realisation `seed`: a spec's `seed=` entry replaced, or
    `;seed=N` appended (a preset's name, a spec without one); `parse_sea` reads it back."""
    parts = label.split(";")
    kept = [q for q in parts if q.split("=", 1)[0].split(":")[-1].strip() != "seed"]
    if len(kept) < len(parts) and ":" in parts[0] and ":" not in kept[0]:  # the seed was the spec's first entry
        kept[0] = parts[0].split(":", 1)[0] + ":" + kept[0]
    return ";".join(kept + [f"seed={int(seed)}"])


def with_seed(sea: Irregular, seed: int) -> Irregular:
    """Realisation `seed` of an irregular sea, labelled so (`seeded_label`)."""
    return dataclasses.replace(sea, seed=int(seed), label=seeded_label(sea.label, seed))


def ensemble(sea, n: int) -> list:
    """`n` realisations of an irregular sea, seeds `sea.seed` to `sea.seed + n - 1`
    (the first the sea as given, relabelled); any other sea alone (it has one)."""
    if not isinstance(sea, Irregular):
        return [sea]
    return [with_seed(sea, sea.seed + k) for k in range(n)]


def record_sea(path) -> Recorded:
    """A `Recorded` sea from a record CSV (docs/data.md); a motion-only record (time,
    roll, pitch and optionally heave, no swing angle) is valid here."""
    return Recorded(label(path), read_record(path, motion_only=True).ship_motion())


DESCRIBE_FLOATS = 24
"""Floats `describe` holds per sample of its series at once (the times, the values and
two derivatives of three axes, the series in edge units, their spectra and
periodograms): its estimate of its peak, with a record's table, which it checks
against the machine's memory (`_memory.check_memory`) before it makes any."""


def describe(sea, duration: float, rate: float = 10.0) -> dict:
    """A sea as data (what `mtaps sea` prints and plots): its kind and parameters, per
    axis the significant amplitude (2 x RMS; deg, deg, m) of its harmonics and of its
    series over [0, `duration`] s, and the curves: the wave spectrum and RAOs (for an
    irregular sea), the series sampled at `rate` Hz and their periodograms, or faster
    where the sea's shortest period needs it (`KNOTS_PER_SHORTEST_PERIOD` samples a
    period: a period under two samples would alias into a slow, false motion)."""
    response = None if isinstance(sea, Recorded) else sea.response()
    if response is not None:
        rate = max(rate, KNOTS_PER_SHORTEST_PERIOD * float(np.max(response[0])) / (2.0 * math.pi))
    samples = int(duration * rate) + 1
    check_series(sea, samples, duration=duration)
    check_memory(samples * DESCRIBE_FLOATS * 8 + (table_bytes([sea], duration) if isinstance(sea, Recorded) else 0),
                 f"the series of sea {sea.label!r} over {duration:g} s ({samples:,} samples at {rate:.3g} Hz)",
                 "give a shorter --duration")
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    t = t[t <= duration]
    if isinstance(sea, Recorded):
        tab = tabulate(sea, duration)
        x = np.asarray(_sampled(tab, t)[0]).T
    else:
        x = evaluate(sea, t)[0]
    to_edge = np.array([180.0 / math.pi, 180.0 / math.pi, 1.0])
    series = x * to_edge[:, None]
    out = {"sea": sea.label, "kind": type(sea).__name__.lower(), "duration_s": duration,
           "series_significant_amplitude": dict(zip(AXIS_UNITS, map(float, 2.0 * series.std(axis=1)))),
           "units": dict(AXIS_UNITS)}
    curves = {"t": t, "series": series}
    freq = np.fft.rfftfreq(t.size, 1.0 / rate) * 2.0 * math.pi
    spectra = np.abs(np.fft.rfft(series - series.mean(axis=1, keepdims=True), axis=1)) ** 2
    curves["periodogram_omega"] = freq
    curves["periodogram"] = spectra * 2.0 / (t.size * rate * 2.0 * math.pi) * 2.0 * math.pi  # one-sided, per rad/s
    if response is not None:
        omega, coef = response
        out["harmonics"] = int(omega.size)
        out["significant_amplitude"] = dict(zip(AXIS_UNITS, map(float, 2.0 * np.sqrt(np.sum(np.abs(coef) ** 2, axis=1) / 2.0) * to_edge)))
    if isinstance(sea, Irregular):
        s = sea.spectrum
        out.update(Hs_m=s.Hs, Tp_s=s.Tp, gamma=s.gamma, heading_deg=sea.heading, seed=sea.seed,
                   band_rad_s=[float(omega.min()), float(omega.max())],
                   rao=getattr(sea.rao, "source", None) or dataclasses.asdict(sea.rao))
        w = np.linspace(0.5 * omega.min(), omega.max(), 600)
        curves.update(omega=w, wave_spectrum=s(w), rao=np.abs(sea.rao(w, sea.heading)) * to_edge[:, None])
    if isinstance(sea, Regular):
        out["components"] = {a: [{"amplitude": amp * (1.0 if a == "heave" else 180.0 / math.pi), "period_s": T,
                                  "phase_deg": math.degrees(ph)} for amp, T, ph in getattr(sea, a)] for a in AXIS_UNITS}
    return {"summary": out, "curves": curves}
