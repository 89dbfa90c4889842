"""What the reproduction reads and starts from: every number the paper reports
(`paper_numbers`, the packaged paper/paper_numbers.csv), the run settings (`Settings`: `FULL`,
`QUICK`), the committed Table 2 fit and gain tables, the presets as the paper's
scenarios take them (the full-scale crane, the prototype from its fit, the
operators' reach), and the steady-state measures every number is read with."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._resources import label, readable, resource
from ..analysis import metrics as _metrics
from ..model.params import Params, set_param
from ..model.presets import _preset_values, hands, preset

NUMBERS_CSV = resource("paper", "paper_numbers.csv")
TABLE2_FIT = resource("identified", "prototype-table2.json")
"""The committed Table 2 identification (`mtaps identify --table2 --out ...`), which
the prototype's runs take their fitted values from."""
COMMITTED_REPORT = resource("report", "reproduction.json")
"""The committed full run, whose calibration `--quick` reads instead of recomputing."""
TUNED_TABLES = {"full-scale": resource("tuning", "gains-full-scale.json"),
                "prototype": resource("tuning", "gains-prototype.json")}
KINDS = ("calibrated", "fitted", "prediction")
SEAS = ("ss3", "ss4")
PROTOTYPE_SEAS = ("stewart-fig11", "stewart-table2")
LABEL = {"none": "uncontrolled", "mtaps": "MTAPS", "hmclm": "HMCLM"}
SWAY_DEG = 10.0
"""The paper's initial sway of the SBP (Figs. 8 and 9), deg; with the rigid clamp the
ASPD starts at it too (theta1 = theta2)."""
BAND_SIGMA_DEG = 0.1
"""How well a band is read off the paper's figures, deg: they print +-1.2 and +-0.5,
one decimal. The calibration's standard errors scale with it."""
CAL_RATE_HZ = 20.0
"""Save rate of the calibration's runs: the full scale's fastest content under the
MTAPS (the 0.4 Hz cable mode) 50 samples a period, as `paper.table2.TABLE2_RATE_HZ`."""
B_PER_K_S = 0.075
"""s, B / K of the full-scale preset (4,800 / 64,000), kept by the calibration."""
CAL_FTOL = 1e-4
"""The calibration stops when a step lowers the cost by less than 0.01 %."""
CAL_MAX_STEPS = 15
KI_BOUNDS = (0.01, 10.0)
"""s/rad, K_i = K_o's search range: 20 times the full-scale preset's 0.5 s/rad, the
gains' plausible range when the committed report was calibrated; the closed loop's
range now reaches 144 s/rad (`model.params.gain_range`), and the bound is kept so that
the calibration stays the committed one."""
PAPER_SAFE_FORCE_N = 280.0


@dataclasses.dataclass(frozen=True)
class Number:
    """One number the paper reports (a row of the packaged paper/paper_numbers.csv)."""

    id: str
    value: float
    unit: str
    kind: str  # one of KINDS
    source: str  # the figure, table or section
    quote: str  # the paper's sentence, or what the value is


REQUIRED = ("band_mtaps", "band_hmclm", "reduction_mtaps", "reduction_hmclm", "improvement", "settling_hmclm",
            "settling_mtaps", "fig11_range",
            *[f"table2_{c}_{a}" for c in ("none", "mtaps", "reduction") for a in _metrics.ANGLES],
            "table2_reduction_mean", "table2_reduction_aspd", "table2_reduction_sbp", "safe_force")
"""The ids the reproduction reads from paper/paper_numbers.csv."""


def _read_json(path, what: str, writer: str) -> dict:
    """A JSON file as a dict; missing or malformed is an error naming it and the
    command that writes it."""
    path = readable(path)
    if not path.is_file():
        raise ParameterError(f"{path} is missing; {writer} writes {what}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ParameterError(f"{path} is not JSON ({err}); {writer} writes {what}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path} is not a JSON object; {writer} writes {what}")
    return doc


def paper_numbers(path=NUMBERS_CSV) -> dict[str, Number]:
    """The paper's reported numbers by id, from `path`; a malformed row, or a missing
    `REQUIRED` id, is an error naming the file (and the line) and what is wrong."""
    path = readable(path)
    lines = [(i + 1, line) for i, line in enumerate(path.read_text().splitlines()) if line and not line.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(line for _, line in lines))))
    header, out = rows[0], {}
    expected = [f.name for f in dataclasses.fields(Number)]
    if header != expected:
        raise ParameterError(f"{path}: header must be {','.join(expected)}, got {','.join(header)}")
    for (lineno, _), row in zip(lines[1:], rows[1:]):
        where = f"{path}:{lineno}"
        if len(row) != len(expected):
            raise ParameterError(f"{where}: {len(row)} fields, expected {len(expected)}")
        rec: dict[str, Any] = dict(zip(expected, row))
        try:
            rec["value"] = float(rec["value"])
        except ValueError:
            raise ParameterError(f"{where}: value {rec['value']!r} is not a number") from None
        if rec["kind"] not in KINDS:
            raise ParameterError(f"{where}: kind {rec['kind']!r}; choose from {', '.join(KINDS)}")
        if rec["id"] in out:
            raise ParameterError(f"{where}: id {rec['id']!r} appears twice")
        out[rec["id"]] = Number(**rec)
    missing = [k for k in REQUIRED if k not in out]
    if missing:
        raise ParameterError(f"{path}: no row for {', '.join(missing)}; the reproduction compares each")
    return out


MIN_DURATION_S = 60.0
"""s, the shortest full run: a steady third of 20 s, longer than the seas' 13 s roll."""
QUICK_MIN_DURATION_S = 20.0


@dataclasses.dataclass(frozen=True)
class Settings:
    """How much a reproduction runs: `duration_s` of every run (the steady state is
    its last third), whether to calibrate (else read `calibration_from`) and whether
    the sensitivity includes the variants that need programs of their own (the
    elastic joint, the lagging winch)."""

    duration_s: float = 120.0
    calibrate: bool = True
    calibration_from: Path | Traversable = COMMITTED_REPORT
    static_variants: bool = True
    sway_plot_s: float = 30.0


FULL = Settings()
QUICK = Settings(duration_s=30.0, calibrate=False, static_variants=False, sway_plot_s=20.0)
"""For CI: 30 s runs (a steady window of 10 s, shorter than ss3's 13 s roll: its
numbers are not the comparison), the committed calibration, no joint or winch
variants."""


def band_deg(summary: dict) -> float:
    """The +-band a run 'stabilises at': the largest steady |angle| of the four, deg
    (`steady_deg`, which `summaries` adds to each run's summary)."""
    return float(max(summary["steady_deg"]["max_abs"].values()))


def half_range_deg(summary: dict) -> float:
    """The largest steady amplitude (half of max - min) of the four angles, deg."""
    return float(max(summary["amplitude_deg"].values()))


def steady_deg(traj) -> dict:
    """The largest |angle| (Hermite reading, `analysis.metrics.max_abs_deg`) and the mean of
    each angle over the last third of a run, deg."""
    t, q, qd = (np.asarray(getattr(traj, k)) for k in ("t", "q", "qd"))
    w = slice(_metrics._window(t.shape[0]), None)
    peak = np.asarray(_metrics.max_abs_deg(jnp.asarray(q[w]), jnp.asarray(qd[w]), jnp.asarray(t[w])))
    return {"max_abs": dict(zip(_metrics.ANGLES, map(float, peak))),
            "mean": dict(zip(_metrics.ANGLES, map(float, np.degrees(q[w].mean(0)))))}


# ---------------------------------------------------------------------------------
# Parameters


def full_scale(gains: dict, sea: str = "ss3", control: str = "none") -> Params:
    """The full-scale preset under `sea` and `control` with `gains` (K, B, Ki, Ko)."""
    p = preset("full-scale", sea, control)
    for name, v in gains.items():
        p = set_param(p, name, float(v))
    return p


def prototype_from_fit(fit: dict, sea: str, control: str) -> Params:
    """The prototype preset with the Table 2 fit's values (`fitted_values`) and clamp."""
    p = preset("prototype", sea, control)
    for name, v in fit["fitted_values"].items():
        p = set_param(p, name, float(v))
    return dataclasses.replace(p, rigid_clamp=fit.get("clamp", "rigid") == "rigid")


def read_table2_fit(path=TABLE2_FIT) -> dict:
    doc = _read_json(path, "it", f"`mtaps identify --table2 --out {path}`")
    if doc.get("kind") != "mtaps-jax table2 fit" or not isinstance(doc.get("fitted_values"), dict):
        raise ParameterError(f"{path} is not a Table 2 fit (`mtaps identify --table2` writes one)")
    return doc


def with_reach(p: Params, reach: float) -> Params:
    """`p` with the operators' hands `reach` m from the SBP's tip at rest (`model.presets.hands`)."""
    hand_in, hand_out = hands(p.crane, p.bodies, reach)
    return eqx.tree_at(lambda q: (q.operators.hand_in, q.operators.hand_out), p, (hand_in, hand_out))


def _reach(name: str) -> float:
    return float(_preset_values(name)[3]["reach"])


# ---------------------------------------------------------------------------------
# Tuned gains, prototype, sensitivity


def tuned_rows(path=TUNED_TABLES["full-scale"]) -> dict:
    """The committed full-scale gain table's MTAPS and joint HMCLM rows by (sea, control):
    the gains, and the table's own nominal figures (its runs: from the 10 deg sway,
    verified with the 0.2 s winch), which the report does not compare; it runs the
    gains in its own scenarios instead."""
    doc = _read_json(path, "it", "`tune --config full-scale`")
    out = {}
    for r in doc.get("rows", []):
        if r.get("kind") not in ("mtaps", "hmclm") or r.get("sea") not in SEAS:
            continue
        amp = [r[f"amplitude_{a}_deg"] for a in _metrics.ANGLES]
        out[(r["sea"], r["kind"])] = {
            "gains": {g: r[g] for g in ("K", "B", "Ki", "Ko") if r.get(g) is not None},
            "band_deg": float(max(amp)), "reduction_mean_pct": r["reduction_mean_pct"],
            "transient_settling_s": r["transient_settling_s"], "status": r.get("violated") or "constraints met",
        }
    missing = [f"{sea} {c}" for sea in SEAS for c in ("mtaps", "hmclm") if (sea, c) not in out]
    if missing:
        raise ParameterError(f"{path} has no row for {', '.join(missing)}; the reproduction runs each sea's tuned "
                             "MTAPS and HMCLM gains")
    return {"source": label(path),
            "winch_tau_s": doc.get("winch_tau_s"), "rows": out}


PROTOTYPE_TUNED_SEA = "stewart-table2"


def prototype_tuned_gains(path=TUNED_TABLES["prototype"]) -> dict:
    """The committed prototype table's MTAPS gains (K, B), tuned under Table 2's
    programme (`PROTOTYPE_TUNED_SEA`) on the plain preset with its Froude-scaled
    winch; the report runs them with ideal winches."""
    doc = _read_json(path, "it", "`tune --config prototype`")
    row = next((r for r in doc.get("rows", []) if r.get("kind") == "mtaps" and r.get("sea") == PROTOTYPE_TUNED_SEA),
               None)
    if row is None:
        raise ParameterError(f"{path} has no MTAPS row for {PROTOTYPE_TUNED_SEA}")
    return {"K": float(row["K"]), "B": float(row["B"])}
