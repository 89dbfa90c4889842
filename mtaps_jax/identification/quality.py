"""Fit quality: does the fitted model explain the records down to their noise?

Three checks on the weighted residual r = (model + bias - measured) / sigma of a fit
(docs/identification.md, "Fit quality"):

- the reduced chi-square |r|^2 / (N - p) against 1 (the fit's `residual_variance`;
  for a correct model and correctly stated white noise it is chi2(N - p) / (N - p),
  whose central 99 % interval `chi2_range` gives);
- each channel's RMS residual in units of its sigma;
- whiteness: the Ljung-Box portmanteau test on each record's and channel's residual
  (Ljung and Box 1978, Biometrika 65, 297), at `WHITENESS_ALPHA` with a Bonferroni
  correction over all the series tested. A model error leaves a smooth residual (a
  phase drift, a wrong amplitude), correlated from sample to sample, long before it
  raises the chi-square: on a 10 s record at 100 Hz a smooth model error of about
  0.3 sigma RMS fails it almost always (0.2 sigma about half the time). Records that
  were filtered against aliasing or resampled carry coloured noise, which can fail a
  correct fit: the warning then speaks of the records, not the model.

A channel whose sigma was estimated from the record itself (third differences,
`estimate_noise`) has a chi-square that measures that estimate as much as the model:
its chi-square and RMS checks are reported as notes, not warnings. Whiteness does not
depend on sigma and is always checked.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

MAX_REDUCED_CHI2 = 2.0
"""Above this the model does not fit the stated noise: a stated noise level is rarely
better than +-40 % (sigma 1.41 x too small doubles the chi-square), while a model
error that doubles the residual's variance is one the user must see."""
MAX_RMS_SIGMA = 1.5
"""A channel whose RMS residual exceeds 1.5 sigma has 2.25 x the variance its noise
explains (its own chi-square 2.25): a misfit of that channel even when the others
keep the total under `MAX_REDUCED_CHI2`."""
WHITENESS_ALPHA = 0.01
"""Family-wise level of the Ljung-Box tests of one fit (Bonferroni over the series):
a correct fit draws a false whiteness warning at most once in a hundred."""
MAX_LAGS = 20
"""At most 20 lags (0.2 s at 100 Hz): a model error's residual is smooth on the
scale of a swing period (~2 s), so its autocorrelation is large at the first lags
already; more lags add degrees of freedom, not power."""
LAG_FRACTION = 5
"""No more lags than a fifth of the samples (Box-Jenkins' rule), so that every
autocorrelation averages enough products."""
CHI2_LEVEL = 0.99
"""Coverage of the reduced chi-square's expected range (`chi2_range`)."""
ACF_BAND_Z = 1.96
"""Half-width, in 1/sqrt(n), of the 95 % band of a white series' autocorrelation
(the plot's band, as MATLAB's `resid` draws it)."""
CAUSES = ("likely causes: a local minimum (try more starts, --starts, or a start closer to the truth, "
          "with --start; the result's `starts` shows whether the starts agreed) or a model error "
          "(check the fixed parameters: the sidecar's `parameters`, "
          "the clamp, the control law, the noise stated in `noise`)")
"""The advice every fit-quality warning ends with."""


def ljung_box_lags(n: int) -> int:
    """Lags of the Ljung-Box test of a series of `n` samples: min(20, n // 5), at
    least 1 (`MAX_LAGS`, `LAG_FRACTION`)."""
    return max(1, min(MAX_LAGS, int(n) // LAG_FRACTION))


def autocorrelation(x, nlags: int) -> np.ndarray:
    """Sample autocorrelation r_0..r_nlags of `x` along its last axis (the mean
    removed; r_k = sum_t x_t x_{t+k} / sum_t x_t^2, the biased estimator Ljung-Box
    uses). A constant series has r_k = 0 for k >= 1."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean(axis=-1, keepdims=True)
    n = x.shape[-1]
    denom = np.sum(x * x, axis=-1)
    out = np.stack([np.sum(x[..., : n - k] * x[..., k:], axis=-1) for k in range(nlags + 1)], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = out / denom[..., None]
    r = np.where(denom[..., None] > 0, r, 0.0)
    r[..., 0] = 1.0
    return r


def ljung_box(x, lags: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ljung-Box statistic Q = n (n + 2) sum_{k=1}^{h} r_k^2 / (n - k) and its p-value
    under whiteness (Q ~ chi2(h)) for series along the last axis of `x`; `lags` h
    defaults to `ljung_box_lags(n)`. No degrees of freedom are taken off for fitted
    parameters: they are not autoregressive coefficients of the residual, and with
    n >> p their effect on the r_k is O(p / n)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    h = ljung_box_lags(n) if lags is None else int(lags)
    if not 1 <= h < n:
        raise ValueError(f"Ljung-Box needs 1 <= lags < n, got lags {h} for n {n}")
    r = autocorrelation(x, h)[..., 1:]
    q = n * (n + 2) * np.sum(r**2 / (n - np.arange(1, h + 1)), axis=-1)
    return q, stats.chi2.sf(q, h)


def chi2_range(dof: int, level: float = CHI2_LEVEL) -> tuple[float, float] | None:
    """Central `level` interval of chi2(dof) / dof: the reduced chi-square of a correct
    model with correctly stated white noise (None without degrees of freedom)."""
    if dof <= 0:
        return None
    tail = (1 - level) / 2
    return float(stats.chi2.ppf(tail, dof) / dof), float(stats.chi2.ppf(1 - tail, dof) / dof)


def _label(rec: str, ch: str) -> str:
    return f"{rec}:{ch}"


def assess(experiments, errors: dict, residual_variance, dof: int) -> dict:
    """The `quality` block of an identification result: the reduced chi-square's
    expected range and check, each record's and channel's RMS in sigma and Ljung-Box
    test, the warnings (`warnings`) and the inconsistencies reported without warning
    because the noise was estimated (`notes`).

    `errors[name]` is record `name`'s (n, c) residual model + bias - measured in SI
    units; `residual_variance` the fit's reduced chi-square.
    """
    series = [(e, j) for e in experiments for j in range(len(e.channels))]
    per_test = WHITENESS_ALPHA / max(1, len(series))
    channels: dict = {}
    high_rms, rms_notes, coloured = [], [], []
    for e, j in series:
        ch = e.channels[j]
        w = np.asarray(errors[e.name][:, j]) / e.sigma[j]
        n = w.size
        lags = ljung_box_lags(n)
        q, p = ljung_box(w, lags)
        rms_sigma = float(np.sqrt(np.mean(w**2)))
        white = bool(p >= per_test)
        channels.setdefault(e.name, {})[ch] = {
            "rms_sigma": rms_sigma,
            "sigma_source": e.sigma_source[j],
            "ljung_box": {"q": float(q), "lags": lags, "p_value": float(p), "white": white},
        }
        if rms_sigma > MAX_RMS_SIGMA:
            (high_rms if e.sigma_source[j] == "metadata" else rms_notes).append(f"{_label(e.name, ch)} ({rms_sigma:.2f})")
        if not white:
            coloured.append(f"{_label(e.name, ch)} (p {float(p):.2g})" if p > 0 else f"{_label(e.name, ch)} (p < 1e-300)")
    stated = all(s == "metadata" for e in experiments for s in e.sigma_source)
    estimated = [_label(e.name, c) for e in experiments for c, s in zip(e.channels, e.sigma_source) if s != "metadata"]
    expected = chi2_range(dof)
    warnings, notes = [], []
    chi2 = residual_variance
    range_text = "" if expected is None else (
        f"; {CHI2_LEVEL:.0%} of a correct fit's lie in [{expected[0]:.3g}, {expected[1]:.3g}] for {dof} degrees of freedom")
    if chi2 is not None and chi2 > MAX_REDUCED_CHI2:
        text = f"reduced chi-square {chi2:.3g} is above {MAX_REDUCED_CHI2:g}{range_text}"
        if stated:
            warnings.append(f"the model does not fit the records' stated noise: {text}; {CAUSES}")
        else:
            notes.append(f"{text}, but the noise of {', '.join(estimated)} was estimated from the records, "
                         "so the chi-square measures that estimate too (not a warning)")
    if high_rms:
        warnings.append(f"RMS residual above {MAX_RMS_SIGMA:g} sigma in " + ", ".join(high_rms) + f"; {CAUSES}")
    if rms_notes:
        notes.append(f"RMS residual above {MAX_RMS_SIGMA:g} sigma in " + ", ".join(rms_notes)
                     + ", whose noise was estimated from the records (not a warning)")
    if coloured:
        warnings.append(
            f"residuals not white (Ljung-Box, alpha {WHITENESS_ALPHA:g} over {len(series)} series, "
            f"Bonferroni: p below {per_test:.2g}) in " + ", ".join(coloured)
            + f": the model leaves structure in the residual; {CAUSES}")
    return {
        "reduced_chi2_range99": None if expected is None else list(expected),
        "chi2_consistent": None if chi2 is None or expected is None else bool(expected[0] <= chi2 <= expected[1]),
        "sigma": "stated" if stated else "estimated for " + ", ".join(estimated),
        "thresholds": {
            "reduced_chi2": MAX_REDUCED_CHI2,
            "rms_sigma": MAX_RMS_SIGMA,
            "whiteness_alpha": WHITENESS_ALPHA,
            "whiteness_alpha_per_series": per_test,
            "ljung_box_lags": f"min({MAX_LAGS}, n // {LAG_FRACTION})",
        },
        "channels": channels,
        "passed": not warnings,
        "warnings": warnings,
        "notes": notes,
    }


def channel_fit(e, err) -> dict:
    """Per channel of experiment `e`, given its (n, c) residual `err` (SI, model -
    measured): RMS (edge units), sigma and its source, RMS / sigma and the normalised
    fit 100 (1 - |y - y_model| / |y - mean y|) (None for a constant channel)."""
    out = {}
    for j, ch in enumerate(e.channels):
        scale = 180 / math.pi if e.units[j] == "deg" else 1.0
        d = np.asarray(err[:, j])
        y = e.data[:, j]
        spread = np.linalg.norm(y - y.mean())
        rms = float(np.sqrt(np.mean(d**2)))
        out[ch] = {
            "rms": rms * scale,
            "unit": e.units[j],
            "sigma": float(e.sigma[j] * scale),
            "sigma_source": e.sigma_source[j],
            "rms_sigma": rms / float(e.sigma[j]),
            "fit_pct": float(100 * (1 - np.linalg.norm(d) / spread)) if spread > 0 else None,
        }
    return out
