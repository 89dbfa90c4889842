"""Response amplitude operators (RAOs): the ship's roll, pitch and heave per metre of
wave amplitude, as complex transfer functions H(w, heading) of the wave frequency
(rad/s) and the wave heading (deg), in the conventions of docs/seas.md:

- heading mu: the direction in which the waves travel, relative to the ship's x1 axis
  (its bow), counter-clockwise seen from above: 0 following seas, 90 waves travelling
  towards +y1 (from starboard), 180 head seas; in [-180, 180];
- a response x(t) = |H| a cos(w t + eps + arg H) to the wave zeta(t) = a cos(w t + eps)
  at the reference point O1: arg H is the response's phase lead on the wave, in deg in
  tables; roll and pitch in rad per metre (deg/m in tables), heave in m per metre.

Two sources: `BoxHull`, closed-form RAOs of a box-shaped hull after Jensen, Mansour
and Olsen (2004), and `RaoTable`, a table read from CSV (`read_rao_csv`), the form in
which BEM codes and vessel documents give them, interpolated in frequency and heading.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from .._errors import ParameterError

G = 9.81  # m/s^2
DOFS = ("roll", "pitch", "heave")


@dataclasses.dataclass(frozen=True)
class BoxHull:
    """Closed-form RAOs of a homogeneously loaded box-shaped hull at zero speed.

    Heave and pitch: Jensen, Mansour and Olsen (2004), "Estimation of ship motions
    using closed-form expressions", Ocean Engineering 31, 61-85 (their heave and
    pitch expressions at Froude number 0, the breadth reduced to C_B B). With
    k = w^2 / g, k_e = k |cos mu|, kappa = exp(-k T) and

        A = 2 sin(k C_B B / 2) exp(-k T),  f = sqrt((1 - k T)^2 + (A^2 / (k C_B B))^2),
        eta = 1 / sqrt((1 - 2 k T)^2 + (A^2 / (k C_B B))^2),

    heave = eta kappa f sin(k_e L / 2) / (k_e L / 2) and pitch = eta kappa f 24 / ((k_e
    L)^2 L) (sin(k_e L / 2) - (k_e L / 2) cos(k_e L / 2)), both signed (a negative value
    is a phase of 180 deg), pitch with the phase of -d zeta / dx1 (a positive pitch
    lowers the bow): it leads the wave at O1 by 90 deg in following seas and lags it
    by 90 deg in head seas.

    Roll (this project's simplification of their roll model, which needs the hull's
    sectional damping): a one-degree-of-freedom oscillator of natural period
    `roll_period` and damping ratio `roll_damping`, driven by the wave slope across
    the ship, k |sin mu|, averaged over the length like heave and reduced by kappa:
    roll = -i sin(mu) kappa k F_L / (1 - r^2 + 2 i zeta r), r = w T_n / (2 pi), F_L the
    heave's length average. Long waves roll the ship with the surface's slope (roll =
    d zeta / dy1: a positive roll lifts the +y1 side).

    Lengths in m, `block` the block coefficient (1), `roll_period` s, `roll_damping` a
    fraction of critical (1).
    """

    length: float
    beam: float
    draught: float
    block: float
    roll_period: float
    roll_damping: float

    def scaled(self, ratio: float) -> "BoxHull":
        """The hull at 1:`ratio` by Froude's law: lengths / ratio, periods / sqrt(ratio)."""
        return BoxHull(self.length / ratio, self.beam / ratio, self.draught / ratio, self.block,
                       self.roll_period / math.sqrt(ratio), self.roll_damping)

    def __call__(self, omega, heading_deg):
        """H (3, n) complex: roll, pitch (rad/m) and heave (m/m) at `omega` (n,) rad/s."""
        w = np.maximum(np.asarray(omega, dtype=float), 1e-9)
        mu = math.radians(heading_deg)
        L, T, Bc = self.length, self.draught, self.block * self.beam
        k = w**2 / G
        ke = np.maximum(k * abs(math.cos(mu)), 1e-12)
        A = 2.0 * np.sin(0.5 * k * Bc) * np.exp(-k * T)
        damping = (A**2 / (k * Bc)) ** 2
        f = np.sqrt((1.0 - k * T) ** 2 + damping)
        eta = 1.0 / np.sqrt((1.0 - 2.0 * k * T) ** 2 + damping)
        kappa = np.exp(-k * T)
        x = 0.5 * ke * L
        along = np.sin(x) / x  # the wave averaged over the length
        heave = eta * kappa * f * along
        pitch_mag = eta * kappa * f * 24.0 / ((ke * L) ** 2 * L) * (np.sin(x) - x * np.cos(x))
        pitch = 1j * np.sign(math.cos(mu)) * pitch_mag
        r = w * self.roll_period / (2.0 * math.pi)
        amplification = 1.0 / (1.0 - r**2 + 2j * self.roll_damping * r)
        roll = -1j * math.sin(mu) * kappa * k * along * amplification
        return np.stack([roll * np.ones_like(w), pitch * np.ones_like(w), heave + 0j])


CRANE_SHIP = BoxHull(
    length=60.0,  # (assumed) an offshore supply vessel's size for an 8 m boom; the paper gives no hull
    beam=14.0,  # (assumed)
    draught=4.5,  # (assumed)
    block=0.7,  # (assumed)
    roll_period=13.0,  # (assumed) the roll period of the paper's ss3 and ss4
    roll_damping=0.1,  # (assumed) 10 % of critical, with bilge keels
)
"""The full-scale preset's hull (docs/seas.md): every value assumed; the prototype's is
this hull at 1:4 (`BoxHull.scaled`)."""


@dataclasses.dataclass(frozen=True)
class RaoTable:
    """RAOs tabulated on a grid: `omega` (nw,) rad/s increasing, `heading_deg` (nh,)
    increasing, `values` (3, nw, nh) complex (rad/m, rad/m, m/m). Interpolated
    bilinearly in frequency and heading on the real and imaginary parts (so a phase
    that wraps between rows interpolates smoothly); zero outside the table's
    frequencies, an error outside its headings."""

    omega: np.ndarray
    heading_deg: np.ndarray
    values: np.ndarray
    source: str = "table"

    def __call__(self, omega, heading_deg):
        h = self.heading_deg
        if not (h[0] - 1e-9 <= heading_deg <= h[-1] + 1e-9):
            raise ParameterError(f"{self.source}: heading {heading_deg:g} deg is outside the table's "
                                 f"[{h[0]:g}, {h[-1]:g}] deg")
        if h.size == 1:
            column = self.values[:, :, 0]
        else:
            j = int(np.clip(np.searchsorted(h, heading_deg, side="right") - 1, 0, h.size - 2))
            s = (heading_deg - h[j]) / (h[j + 1] - h[j])
            column = (1.0 - s) * self.values[:, :, j] + s * self.values[:, :, j + 1]
        w = np.asarray(omega, dtype=float)
        out = np.zeros((3, w.size), dtype=complex)
        for a in range(3):
            out[a] = (np.interp(w, self.omega, column[a].real, left=0.0, right=0.0)
                      + 1j * np.interp(w, self.omega, column[a].imag, left=0.0, right=0.0))
        return out


_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*\[([^\]]+)\]\s*$")
RAO_COLUMNS = {
    "omega": {"rad/s": 1.0},
    "heading": {"deg": 1.0},
    **{f"{d}_amp": ({"m/m": 1.0} if d == "heave" else {"deg/m": math.pi / 180.0, "rad/m": 1.0}) for d in DOFS},
    **{f"{d}_phase": {"deg": 1.0} for d in DOFS},
}
"""The RAO table's columns and their units (docs/seas.md)."""


def read_rao_csv(path) -> RaoTable:
    """Read an RAO table: one header line of `name [unit]` columns (`RAO_COLUMNS`), one
    row per (frequency, heading); every heading lists the same strictly increasing
    frequencies. Each problem is a `ParameterError` naming the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: no such RAO table")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ParameterError(f"{path}: not a text file (UTF-8); an RAO table is a CSV of `name [unit]` columns "
                             "(docs/seas.md)") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) < 2:
        raise ParameterError(f"{path}: an RAO table needs a header and at least one row")
    names, scale = [], {}
    for k, cell in enumerate(lines[0].split(",")):
        m = _HEADER.match(cell)
        if not m:
            raise ParameterError(f"{path}: line 1, column {k + 1}: header {cell.strip()!r} is not `name [unit]`")
        name, unit = m.group(1), m.group(2).strip()
        if name in RAO_COLUMNS:
            if unit not in RAO_COLUMNS[name]:
                raise ParameterError(f"{path}: line 1: {name} must be in {' or '.join(RAO_COLUMNS[name])}, got {unit}")
            scale[name] = RAO_COLUMNS[name][unit]
        names.append(name)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ParameterError(f"{path}: line 1: column(s) {', '.join(twice)} given twice; give each once")
    missing = [c for c in RAO_COLUMNS if c not in names]
    if missing:
        raise ParameterError(f"{path}: line 1: missing column(s) {', '.join(missing)} (docs/seas.md)")
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(names):
            raise ParameterError(f"{path}: line {i}: {len(cells)} values for {len(names)} columns")
        try:
            values = [float(c) for c in cells]
        except ValueError:
            raise ParameterError(f"{path}: line {i}: a value is not a number") from None
        for name, v in zip(names, values):
            if not math.isfinite(v):
                raise ParameterError(f"{path}: line {i}, column {name}: NaN or infinite value")
        rows.append(values)
    data = np.array(rows)
    col = {n: data[:, names.index(n)] * scale[n] for n in RAO_COLUMNS}
    for d in DOFS:
        bad = np.flatnonzero(col[f"{d}_amp"] < 0)
        if bad.size:
            raise ParameterError(f"{path}: line {int(bad[0]) + 2}, column {d}_amp: a negative amplitude; an RAO's "
                                 "amplitude is a modulus (>= 0), its sign belongs in the phase (+180 deg)")
    headings = np.unique(col["heading"])
    if headings[0] < -180 or headings[-1] > 180:
        raise ParameterError(f"{path}: heading: values must lie in [-180, 180] deg")
    freqs = None
    values = np.zeros((3, 0, headings.size), dtype=complex)
    for j, h in enumerate(headings):
        sel = col["heading"] == h
        w = col["omega"][sel]
        if np.any(w <= 0) or np.any(np.diff(w) <= 0):
            raise ParameterError(f"{path}: omega: at heading {h:g} deg the frequencies must be positive and "
                                 "strictly increasing")
        if freqs is None:
            freqs = w
            values = np.zeros((3, w.size, headings.size), dtype=complex)
        elif w.shape != freqs.shape or not np.allclose(w, freqs):
            raise ParameterError(f"{path}: omega: heading {h:g} deg lists other frequencies than heading "
                                 f"{headings[0]:g} deg; give every heading the same frequencies")
        for a, d in enumerate(DOFS):
            values[a, :, j] = col[f"{d}_amp"][sel] * np.exp(1j * np.radians(col[f"{d}_phase"][sel]))
    assert freqs is not None  # the table has a row, so a heading
    if freqs.size < 2:
        raise ParameterError(f"{path}: omega: an RAO table needs at least 2 frequencies")
    return RaoTable(freqs, headings, values, source=str(path))


def write_rao_csv(path, rao, omega, headings_deg) -> None:
    """Tabulate `rao` (a `BoxHull` or `RaoTable`) at `omega` (rad/s) and
    `headings_deg` as a CSV table `read_rao_csv` reads (angles in deg/m)."""
    Path(path).write_text(rao_csv(rao, omega, headings_deg))


def rao_csv(rao, omega, headings_deg) -> str:
    """The text of `write_rao_csv`'s table (for a caller that writes it atomically)."""
    lines = ["omega [rad/s],heading [deg],roll_amp [deg/m],roll_phase [deg],pitch_amp [deg/m],"
             "pitch_phase [deg],heave_amp [m/m],heave_phase [deg]"]
    for h in headings_deg:
        H = rao(np.asarray(omega, dtype=float), float(h))
        for i, w in enumerate(omega):
            r, p, z = H[:, i]
            lines.append(",".join(f"{v:.10g}" for v in (
                w, h, math.degrees(abs(r)), math.degrees(np.angle(r)), math.degrees(abs(p)),
                math.degrees(np.angle(p)), abs(z), math.degrees(np.angle(z)))))
    return "\n".join(lines) + "\n"
