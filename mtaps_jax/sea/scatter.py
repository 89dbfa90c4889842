"""A wave scatter diagram: the long-term probabilities of the sea states of a site or
route over significant wave height and a wave period (`Scatter`, read from a CSV file
by `read_scatter`), on which an operability chart's limits give the workability
(`workability`). docs/operability.md, "Workability".

The file: a header `hs_m,tp=5,tp=7,...` (or `tz=...`: zero-upcrossing periods), each
period a bin's centre in s; then one row per Hs bin, its first value the bin's upper
edge in m (a sea state in the bin is taken at its upper edge: the conservative side),
the others the bin's occurrences (counts or probabilities, normalised here). A zero
upcrossing period is converted to the peak period of the chart's JONSWAP spectrum by
DNV-RP-C205's relation for JONSWAP spectra (`tp_of_tz`)."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path

import numpy as np

from .._errors import ParameterError
from .._schema import number


def tz_over_tp(gamma: float) -> float:
    """Tz / Tp of a JONSWAP spectrum of peak enhancement `gamma` (1 <= gamma < 7):
    0.6673 + 0.05037 gamma - 0.006230 gamma^2 + 0.0003341 gamma^3 (DNV-RP-C205, section
    3.5.5; 0.7118 for Pierson-Moskowitz, 0.7777 at gamma 3.3)."""
    return 0.6673 + 0.05037 * gamma - 0.006230 * gamma**2 + 0.0003341 * gamma**3


def tp_of_tz(tz, gamma: float = 3.3):
    """s, the peak period of the JONSWAP spectrum of zero-upcrossing period `tz` (s)."""
    return np.asarray(tz, dtype=float) / tz_over_tp(gamma)


@dataclasses.dataclass(frozen=True)
class Scatter:
    """A scatter diagram: each Hs bin's upper edge (m, increasing), each period bin's
    centre as a peak period (s, increasing), and the bins' probabilities (hs x tp,
    summing to 1); `period` says what the file gave ("tp", or "tz" converted at
    `gamma`) and `source` its file."""

    hs_upper: np.ndarray
    tp: np.ndarray
    probability: np.ndarray
    period: str
    gamma: float
    source: str


def read_scatter(path, gamma: float = 3.3) -> Scatter:
    """The scatter diagram in the CSV file `path` (module docstring); anything else is an
    error naming the file, the row or column and what to fix."""
    where = f"--scatter {path}"
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ParameterError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ParameterError(f"{where}: cannot be read as text ({err})") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if len(rows) < 2:
        raise ParameterError(f"{where}: give a header (hs_m,tp=5,tp=7,...) and at least one row of occurrences")
    head = [c.strip() for c in rows[0]]
    if head[0] != "hs_m" or len(head) < 2:
        raise ParameterError(f"{where}: the header must start with hs_m, then one column per period bin (tp=S or "
                             f"tz=S), got {','.join(head)}")
    kinds = {h.partition("=")[0] for h in head[1:]}
    if len(kinds) != 1 or not kinds <= {"tp", "tz"} or not all("=" in h for h in head[1:]):
        raise ParameterError(f"{where}: the period columns must all be tp=S (peak periods) or all tz=S "
                             f"(zero-upcrossing periods), got {','.join(head[1:])}")
    period = kinds.pop()
    periods = np.array([number(h.partition("=")[2], f"{where}: column {h}") for h in head[1:]])
    if np.any(periods <= 0) or np.any(np.diff(periods) <= 0):
        raise ParameterError(f"{where}: the period bins must be positive and increase, got {periods.tolist()}")
    hs, occ = [], []
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise ParameterError(f"{where}: row {k} has {len(r)} values, the header {len(head)}")
        hs.append(number(r[0], f"{where}: row {k}, hs_m"))
        occ.append([number(c, f"{where}: row {k}") for c in r[1:]])
    hs_upper, p = np.array(hs), np.array(occ)
    if np.any(hs_upper <= 0) or np.any(np.diff(hs_upper) <= 0):
        raise ParameterError(f"{where}: the Hs bins' upper edges must be positive and increase, got {hs_upper.tolist()}")
    if np.any(p < 0):
        raise ParameterError(f"{where}: an occurrence is negative; give counts or probabilities >= 0")
    total = float(p.sum())
    if not total > 0 or not math.isfinite(total):
        raise ParameterError(f"{where}: the occurrences sum to {total:g}; give some sea states")
    tp = periods if period == "tp" else tp_of_tz(periods, gamma)
    return Scatter(hs_upper, tp, p / total, period, float(gamma), str(path))


def froude(scatter: Scatter, scale: float) -> Scatter:
    """The full-scale `scatter` at a model scale 1:`scale` (heights / scale, periods /
    sqrt(scale)): a model preset's chart reads the site's diagram so."""
    return dataclasses.replace(scatter, hs_upper=scatter.hs_upper / scale, tp=scatter.tp / math.sqrt(scale))


def workability(scatter: Scatter, tps, limits) -> tuple[float, float]:
    """(workability, uncovered): the probability of the scatter's sea states whose Hs
    (its bin's upper edge) is within the limit at its peak period, `limits` (m) given
    at the chart's periods `tps` (s, increasing) and interpolated linearly between them;
    and the probability of the sea states whose period lies outside the chart's, which
    count as not workable (the chart says nothing of them)."""
    tps, limits = np.asarray(tps, dtype=float), np.asarray(limits, dtype=float)
    inside = (scatter.tp >= tps[0] - 1e-9) & (scatter.tp <= tps[-1] + 1e-9)
    at = np.interp(scatter.tp, tps, limits)
    ok = (scatter.hs_upper[:, None] <= at[None, :]) & inside[None, :]
    return float(scatter.probability[ok].sum()), float(scatter.probability[:, ~inside].sum())
