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
fit can be predicted with the estimates (`validate`)."""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._errors import FitError, ParameterError, require_x64
from ..model.simulate import SolverConfig
from ..sea.records import SWING
from .assessment import _fit_quality, _fitted_validity, _validate, profile_likelihood
from .estimate import FreeParameter, least_squares, uncertainty
from .experiments import Experiment, experiment, omission_warnings
from .problem import (
    FIT_SOLVER,
    _apply_shared,
    _at_record_value,
    _bounds,
    _build_residual,
    _parse_free,
    _residual_blocks,
    with_initial_rates,
)
from .quality import assess
from .starts import SENSITIVITY as _SENSITIVITY
from .starts import (
    mode_range,
    scatter,
    spectral_start,
)

JACOBIAN_RTOL, JACOBIAN_ATOL = 1e-4, 1e-6
"""Tolerances of the solves that give the iterations' Jacobians: a Gauss-Newton
direction needs the Jacobian to ~1e-3, and these take a third of the steps of the
fit's own tolerances. Costs, and the Jacobian at the optimum (the covariance), use
`FIT_SOLVER`'s."""
SCHEMA_VERSION = 4
"""2: `residual_variance` is the reduced chi-square cost / dof for every fit (in 1 it
was fixed at 1 where sigma was stated); `quality`, `validity`, `validation`,
`covariance` and `provenance` added. 3: `preset`, the preset the records name (null
when they name different ones), which `tune --from-fit` checks. 4:
`initial_state`, how each record's initial angles and rates were set, with their
standard errors; initial rates (`<angle>_dot_0@REC`) among the free parameters."""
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
MAX_STARTS = 64
"""Starts at most: they are solved together, one batch over every record's first
window, whose memory and time grow with their number; 64 is ten times the default
and scatters a handful of parameters densely within their plausible ranges."""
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



@dataclasses.dataclass(frozen=True)
class Estimate:
    """One free parameter's fitted value and its uncertainty, in its edge unit
    (`identification.estimate.uncertainty`)."""

    value: float
    """The estimate, `unit`."""
    unit: str
    """The edge unit (as `mtaps params` gives it; deg for angles)."""
    start: float
    """Where the fit started, `unit`."""
    se: float | None
    """Standard error, `unit` (the delta method through the internal coordinate); None
    where unidentifiable (or not finite)."""
    ci95: tuple[float | None, float | None] | None
    """The 95 % interval, `unit` (t quantile on the residual degrees of freedom, in the
    internal coordinate); None where unidentifiable, an end None where unbounded."""
    transform: str
    """The internal coordinate: "log" (positive parameters) or "linear"."""
    status: str
    """"identified", "poorly identified" or "unidentifiable"."""

    @classmethod
    def from_json(cls, doc: dict) -> "Estimate":
        ci = doc["ci95"]
        return cls(doc["value"], doc["unit"], doc["start"], doc["se"], None if ci is None else (ci[0], ci[1]),
                   doc["transform"], doc["status"])

    def to_json(self) -> dict:
        return {"value": self.value, "unit": self.unit, "start": self.start, "se": self.se,
                "ci95": None if self.ci95 is None else list(self.ci95), "transform": self.transform,
                "status": self.status}


@dataclasses.dataclass(frozen=True)
class Convergence:
    """The optimiser's run (the result's `optimizer` block)."""

    converged: bool
    """Whether Levenberg-Marquardt met its stopping test within `max_steps`."""
    steps: int
    """Steps taken in the final stage."""
    max_steps: int
    horizons_s: tuple[float, ...]
    """The continuation's windows, s from each record's start."""
    horizons_from: str
    """"model" (`model_horizons`) or "given"."""
    fastest_mode_hz: float
    slowest_mode_hz: float
    """Hz, the modes at the start that set the windows (`_mode_range`)."""
    shared_stages: int
    """Windows the multi-start's starts shared (0 with one start)."""
    start_cost: float | None
    """The cost |r|^2 at the start of the winning start's history."""
    history: tuple[dict, ...]
    """The winning start's steps (cost, values, damping ...), JSON-ready."""
    method: str = "Levenberg-Marquardt (Marquardt scaling, Nielsen damping), jacfwd through diffrax"

    def to_json(self) -> dict:
        return {"method": self.method, "converged": self.converged, "steps": self.steps, "max_steps": self.max_steps,
                "horizons_s": list(self.horizons_s), "horizons_from": self.horizons_from,
                "fastest_mode_hz": self.fastest_mode_hz, "slowest_mode_hz": self.slowest_mode_hz,
                "shared_stages": self.shared_stages, "start_cost": self.start_cost, "history": list(self.history)}


@dataclasses.dataclass(frozen=True)
class Fit:
    """An identification (`identify`), its quantities as attributes; `result` (and
    `fit[key]`, the same) is the JSON report made from them (docs/identification.md),
    as `mtaps identify --out` writes it. `experiments` are the fitted records,
    `fitted[name]` the model (with biases) on each record's samples, (n, c) in SI
    units, for plots; `validation` and `predicted[name]` the same for the records
    predicted, not fitted."""

    experiments: tuple[Experiment, ...]
    fitted: dict
    estimates: dict[str, Estimate]
    """The free parameters' values, standard errors and intervals, by free name, in
    the order fitted."""
    correlation: np.ndarray
    """The estimates' correlation matrix (n, n), in `estimates`' order; NaN in the
    rows and columns of unidentifiable parameters."""
    reduced_chi2: float | None
    """|r|^2 / dof, the residuals in their stated (or estimated) sigma: 1 when the
    model fits to the noise (`quality.reduced_chi2_range99` its 99 % range); None
    without degrees of freedom. The report's `residual_variance`."""
    cost: float
    """|r|^2 at the estimates."""
    residuals: int
    """Residuals fitted (samples x channels over the records)."""
    dof: int
    """Residual degrees of freedom: `residuals` less the free parameters."""
    warnings: tuple[str, ...]
    """Every warning: the records', the estimates', the fit quality's and the validation's."""
    channel_fit: dict[str, dict]
    """Per fitted record, per channel: RMS residual (edge units), sigma and its
    source, RMS / sigma and the normalised fit % (`quality.channel_fit`); the
    report's `fit`."""
    quality: dict
    """The fit-quality checks against the noise (`quality.assess`: the chi-square's
    range and verdict, each channel's RMS in sigma and whiteness, `passed`,
    `warnings`, `notes`), JSON-ready."""
    convergence: Convergence
    """The optimiser's run; the report's `optimizer`."""
    records: tuple[dict, ...]
    """Each fitted record's name, samples, duration_s, channels and frames."""
    preset: str | None
    """The preset the records name (None when they name different ones)."""
    jacobian: dict
    """The weighted Jacobian's spectrum at the estimates (internal coordinates), its
    rank and the directions the data do not inform, JSON-ready."""
    covariance: dict
    """The covariance in internal and edge coordinates, JSON-ready
    (docs/identification.md, "Covariance")."""
    sigma: str
    """Whether the covariance is scaled by the residual variance."""
    t_quantile: float
    """The quantile of the 95 % intervals."""
    validity: dict
    """Per fitted record, the model's limits of validity at the estimates."""
    validation_fit: dict
    """The validation records' channel fits and warnings (the report's `validation`)."""
    start_from_data: dict | None
    """The start the records' spectra gave (peaks, mapping, initial states), or None."""
    profile: dict | None
    """Profile-likelihood intervals by free name, or None."""
    initial_state: dict
    """Per fitted record and state entry (`theta1` ... `psi2`, `theta1_dot` ...): its
    `value` (deg or deg/s), `se` (None where not estimated), how it was set
    (`source`: fitted, the first window's estimate, the metadata, a rate column, the
    cable's under the rigid clamp) and the first window's estimate where there was one
    (`initial_state`)."""
    starts: dict
    """The multi-start's table (`_starts_summary`)."""
    solver: dict
    """The solver's name and tolerances."""
    elapsed_s: float
    """Wall-clock seconds of the fit."""
    validation: tuple[Experiment, ...] = ()
    predicted: dict = dataclasses.field(default_factory=dict)
    """The validation records and the model's prediction of each, (n, c) SI."""

    @property
    def free(self) -> list[str]:
        """The free parameters' names, in order."""
        return list(self.estimates)

    @property
    def result(self) -> dict:
        """The JSON report (docs/identification.md; `SCHEMA_VERSION`), made afresh from
        the attributes at each call."""
        corr = [[None if not np.isfinite(c) else round(float(c), 6) for c in row] for row in self.correlation]
        return {
            "schema_version": SCHEMA_VERSION,
            "kind": "mtaps-jax identification",
            "preset": self.preset,
            "records": [dict(r) for r in self.records],
            "free": self.free,
            "estimates": {name: e.to_json() for name, e in self.estimates.items()},
            "correlation": {"names": self.free, "matrix": corr},
            "jacobian": self.jacobian,
            "covariance": self.covariance,
            "residual_variance": self.reduced_chi2,
            "sigma": self.sigma,
            "cost": self.cost,
            "residuals": self.residuals,
            "dof": self.dof,
            "t_quantile": self.t_quantile,
            "warnings": list(self.warnings),
            "fit": self.channel_fit,
            "quality": self.quality,
            "validity": self.validity,
            "validation": self.validation_fit,
            "start_from_data": self.start_from_data,
            "profile": self.profile,
            "initial_state": self.initial_state,
            "starts": self.starts,
            "optimizer": self.convergence.to_json(),
            "solver": self.solver,
            "elapsed_s": self.elapsed_s,
        }

    def __getitem__(self, key):
        """The JSON report's entry `key` (`result[key]`)."""
        return self.result[key]


def _initial_report(exps, fparams, targets, estimates) -> dict:
    """`Fit.initial_state`: per record, every state entry's value (deg, deg/s), its
    standard error and how it was set."""
    out = {}
    for e in exps:
        fitted = {int(t.key): f.name for f, t in zip(fparams, targets) if t.kind == "initial" and t.record == e.name}
        rigid = bool(e.params.rigid_clamp)
        rows = {}
        for i in range(8):
            a = SWING[i % 4]
            key = a if i < 4 else f"{a}_dot"
            info = e.initial.get(a, {})
            own = i if not (rigid and i % 4 >= 2) else i - 2  # the rigid SBP's entries are the cable's
            row: dict = {"unit": "deg" if i < 4 else "deg/s"}
            if own in fitted:
                est = estimates[fitted[own]]
                row.update(value=est["value"], se=est["se"], source="fitted" if own == i else
                           f"fitted {fitted[own]} (rigid clamp)", free=fitted[own])
            else:
                row.update(value=math.degrees(float(e.y0[i])), free=None)
                if i < 4:
                    row.update(source=info.get("source", "zero"), se=info.get("angle_se_deg"))
                else:
                    row.update(source=info.get("rate_source", "zero"),
                               se=info.get("rate_se_deg_s") if "rate_estimate_deg_s" in info else None)
            if "rate_estimate_deg_s" in info and not (rigid and i % 4 >= 2):
                row["first_window"] = ({k: info[k] for k in ("angle_deg", "angle_se_deg", "window_samples", "modes_hz")}
                                       if i < 4 else
                                       {k: info[k] for k in ("rate_estimate_deg_s", "rate_se_deg_s", "rate_t",
                                                             "rate_threshold", "rate_deg_s", "rate_decision")})
            rows[key] = row
        out[e.name] = rows
    return out


def _nearer_bound(f: FreeParameter, u, lo: float, hi: float) -> float:
    """The bound of [lo, hi] (edge units) that the internal coordinate `u` stopped at."""
    return lo if abs(u - f.to_internal(lo)) < BOUND_TOLERANCE else hi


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
    fix_initial_rates: bool = False,
    progress=sys.stderr,
) -> "Fit":
    """Fit the free parameters to one or more records.

    **Arguments:**
    - `records`: paths, `Record`s or `Experiment`s.
    - `free`: parameter names as in `mtaps params`, optionally `NAME@RECORD` for one
      record only; `bias_<channel>` for a constant sensor bias (deg or N, shared by
      the records unless `@RECORD`); `<angle>_0` (e.g. `theta1_0`) for an initial
      angle (deg), `<angle>_dot_0` (e.g. `theta1_dot_0`) for an initial rate (deg/s),
      each estimated per record (`@RECORD` for one); under the rigid clamp only the
      cable's (theta1, psi1), which the SBP follows.
    - `fix_initial_rates`: hold the initial rates at the first window's estimate
      (`identification.starts.initial_state`). By default a record whose initial
      angles are free and which has no rate column gets their rates freed with them
      (`with_initial_rates`), started from that estimate (zero unless its test
      rejects zero).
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

    **Returns:** a `Fit`: estimates with standard errors and 95 % intervals
    (`Estimate`), correlation, covariance, the Jacobian's singular values, warnings,
    the fit per record and channel with its checks against the noise
    (`reduced_chi2`, `channel_fit`, `quality`), the validation records' fit and the
    optimiser's run (`convergence`); its `result` is the JSON report made from them
    (docs/identification.md).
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
    fitted_presets = {p for e in exps if (p := e.omissions.get("preset")) is not None}
    for e in vexps:
        named = e.omissions.get("preset")
        if named is not None and fitted_presets and named not in fitted_presets:
            raise ParameterError(
                f"validation record {e.name} is of the {named} preset, the fitted records of "
                f"{', '.join(sorted(fitted_presets))}: a fit of one rig predicts none of another's runs; validate on "
                "records of the fitted rig")
    names = [e.name for e in exps + vexps]
    if len(set(names)) != len(names):
        raise ParameterError("two records (fitted or validation) share a name; rename one "
                             "(records are named by their file)")
    if not (isinstance(starts, int) and 1 <= starts <= MAX_STARTS):
        raise ParameterError(f"starts must be a whole number from 1 to {MAX_STARTS}, got {starts!r} (they are solved "
                             f"together; the default is {DEFAULT_STARTS})")
    explicit = dict(start or {})
    free = list(free) if fix_initial_rates else with_initial_rates(list(free), exps)
    fparams, targets = _parse_free(free, exps, start)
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
                f"{f.name} "
                f"{float(f.from_internal(f.to_internal(_nearer_bound(f, u_opt[fparams.index(f)], lo, hi)))):.4g} "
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
    corr = np.array([[np.nan if c is None else c for c in row] for row in report["correlation"]["matrix"]], float)
    return Fit(
        experiments=tuple(exps),
        fitted={e.name: e.data + errors[e.name] for e in exps},
        estimates={f.name: Estimate.from_json(report["estimates"][f.name]) for f in fparams},
        correlation=corr.reshape(len(fparams), len(fparams)),
        reduced_chi2=report["residual_variance"],
        cost=report["cost"],
        residuals=report["residuals"],
        dof=report["dof"],
        warnings=tuple(report["warnings"]),
        channel_fit=_fit_quality(exps, errors),
        quality=quality,
        convergence=Convergence(
            converged=converged, steps=steps, max_steps=max_steps,
            horizons_s=tuple(round(float(h), 4) for h in windows),
            horizons_from="model" if horizons is None else "given",
            fastest_mode_hz=round(fastest, 4), slowest_mode_hz=round(slowest, 4),
            shared_stages=shared if len(start_points) > 1 else 0, start_cost=cost0, history=tuple(history)),
        records=tuple({"name": e.name, "samples": int(e.ts.shape[0]), "duration_s": float(e.ts[-1] - e.ts[0]),
                       "channels": list(e.channels), "frames": list(e.frames)} for e in exps),
        preset=presets[0] if len(presets) == 1 else None,
        jacobian=report["jacobian"],
        covariance=report["covariance"],
        sigma=report["sigma"],
        t_quantile=report["t_quantile"],
        validity=validity,
        validation_fit={"records": vreport, "warnings": vwarnings},
        start_from_data=data_report or None,
        profile=profiles or None,
        initial_state=_initial_report(exps, fparams, targets, report["estimates"]),
        starts=_starts_summary(table, fparams, report["cost"]),
        solver={"name": solver.solver, "rtol": float(solver.rtol), "atol": float(solver.atol)},
        elapsed_s=round(time.perf_counter() - t0, 2),
        validation=tuple(vexps),
        predicted=predicted,
    )
