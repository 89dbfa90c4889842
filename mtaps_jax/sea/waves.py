"""Irregular waves: the JONSWAP spectrum and its realisation as a sum of harmonics.

The wave elevation at the ship's reference point O1 is

    zeta(t) = sum_k a_k cos(w_k t + eps_k),   a_k = sqrt(2 S(w_k) dw),

with the frequencies w_k jittered within equal bins of width dw over `BAND` (seeded),
so that the sum has no common period, and the phases eps_k uniform on [0, 2 pi)
(seeded). The amplitudes are deterministic: the record's variance is the discrete sum
sum_k a_k^2 / 2, which tends to the spectrum's integral as the bins narrow
(docs/seas.md).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.integrate import quad

from .._errors import ParameterError

G = 9.81  # m/s^2, as the presets
SIGMA_BELOW, SIGMA_ABOVE = 0.07, 0.09
"""JONSWAP's peak widths below and above the peak frequency (Hasselmann et al. 1973)."""
BAND = (0.5, 5.0)
"""The harmonics' band in multiples of the peak frequency: below 0.5 w_p the spectrum
holds exp(-20) of its energy, above 5 w_p 0.2 % (the Pierson-Moskowitz tail)."""
HARMONICS = 256
"""Harmonics of a realisation (at least 200): bins of 0.018 w_p."""
MIN_HARMONICS = 200
MAX_HARMONICS = 65_536
"""Harmonics of a realisation at most: bins of 7e-5 w_p, whose realisation repeats
after 2 pi / dw, some 14,000 peak periods; more resolves nothing a run can see and
only costs (each harmonic is summed at every sample of the sea's series)."""


def _shape(omega, wp, gamma):
    """The JONSWAP spectrum's shape: w^-5 exp(-5/4 (w_p/w)^4) gamma^r (not normalised)."""
    w = np.asarray(omega, dtype=float)
    sigma = np.where(w <= wp, SIGMA_BELOW, SIGMA_ABOVE)
    r = np.exp(-((w - wp) ** 2) / (2.0 * sigma**2 * wp**2))
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        s = w**-5.0 * np.exp(-1.25 * (wp / w) ** 4) * gamma**r
    return np.where(w > 0, s, 0.0)


@dataclasses.dataclass(frozen=True)
class Jonswap:
    """A JONSWAP wave spectrum S(w) (m^2 s/rad), scaled so that its zeroth moment is
    exactly Hs^2 / 16 (4 sqrt(m0) = Hs); gamma = 1 is the Pierson-Moskowitz spectrum.

    `Hs` significant wave height (m), `Tp` peak period (s), `gamma` peak enhancement (1).
    """

    Hs: float
    Tp: float
    gamma: float = 3.3

    def __post_init__(self):
        for name, v in (("Hs", self.Hs), ("Tp", self.Tp)):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"sea: {name} = {v:g} must be a positive number")
        if not (math.isfinite(self.gamma) and self.gamma >= 1):
            raise ParameterError(f"sea: gamma = {self.gamma:g} must be at least 1 (1: Pierson-Moskowitz)")

    @property
    def peak_frequency(self) -> float:
        """w_p = 2 pi / Tp, rad/s."""
        return 2.0 * math.pi / self.Tp

    def __call__(self, omega):
        wp = self.peak_frequency
        return self._scale * _shape(omega, wp, self.gamma)

    @functools.cached_property
    def _scale(self) -> float:
        wp = self.peak_frequency
        # The Pierson-Moskowitz shape integrates to 1 / (5 w_p^4) in closed form; the
        # peak enhancement's share is integrated numerically over its few peak widths.
        extra, _ = quad(lambda w: _shape(w, wp, self.gamma) - _shape(w, wp, 1.0), 0.5 * wp, 2.0 * wp,
                        points=[wp], limit=200, epsabs=0.0, epsrel=1e-10)
        return self.Hs**2 / 16.0 / (1.0 / (5.0 * wp**4) + extra)


@dataclasses.dataclass(frozen=True)
class Harmonics:
    """A realisation: `omega` (n,) rad/s, `amplitude` (n,) m and `phase` (n,) rad of the
    wave elevation at O1, zeta(t) = sum_k amplitude_k cos(omega_k t + phase_k)."""

    omega: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray

    @property
    def variance(self) -> float:
        """The realisation's variance, m^2: sum_k a_k^2 / 2."""
        return float(np.sum(self.amplitude**2) / 2.0)


def check_harmonics(n: int, where: str = "sea") -> None:
    """Refuse a number of harmonics outside [`MIN_HARMONICS`, `MAX_HARMONICS`], the
    error led by `where` (a spec: `sea 'jonswap:...'`)."""
    if not MIN_HARMONICS <= n <= MAX_HARMONICS:
        raise ParameterError(f"{where}: harmonics={n} must lie in [{MIN_HARMONICS}, {MAX_HARMONICS}] (the default "
                             f"{HARMONICS} resolves a 20 min run)")


def realise(spectrum: Jonswap, seed: int, n: int = HARMONICS) -> Harmonics:
    """`n` harmonics of `spectrum` over `BAND`, frequencies jittered within their
    bins and phases drawn from `numpy.random.default_rng(seed)`."""
    check_harmonics(n)
    wp = spectrum.peak_frequency
    lo, hi = BAND[0] * wp, BAND[1] * wp
    dw = (hi - lo) / n
    rng = np.random.default_rng(seed)
    omega = lo + dw * (np.arange(n) + rng.uniform(0.0, 1.0, n))
    phase = rng.uniform(0.0, 2.0 * math.pi, n)
    return Harmonics(omega, np.sqrt(2.0 * spectrum(omega) * dw), phase)


STEEPNESS = ((8.0, 1.0 / 15.0), (15.0, 1.0 / 25.0))
"""DNV-RP-C205 (3.5.5.4): the average steepness S_p = 2 pi Hs / (g Tp^2) of a sea state
is at most 1/15 for Tp <= 8 s and 1/25 for Tp >= 15 s, linearly between (periods at
full scale): steeper seas break."""


def steepness_limit(tp, scale: float = 1.0, g: float = G) -> np.ndarray:
    """m, the largest Hs of a sea state of peak period `tp` (s) within the steepness
    envelope (`STEEPNESS`), at a model scale 1:`scale` (Froude: periods sqrt(scale)
    shorter, heights `scale` times smaller; steepness is kept)."""
    tp = np.asarray(tp, dtype=float)
    if np.any(~np.isfinite(tp)) or np.any(tp <= 0):
        raise ParameterError(f"a peak period must be a positive number of seconds, got {tp}")
    (t0, s0), (t1, s1) = STEEPNESS
    steepness = np.interp(tp * math.sqrt(scale), [t0, t1], [s0, s1])
    return steepness * g * tp**2 / (2.0 * math.pi)
