"""The paper's results beside the simulator's (`mtaps reproduce`): every number the
paper reports (the packaged paper/paper_numbers.csv), the scenarios of its Figs. 4 to 9, 11 and 12
and Tables 1 and 2, a calibration of the full-scale gains it does not publish, and
how much each reproduced number moves with the values it does not give.

**Calibration** (the paper publishes no full-scale gains), in two steps that each
leave one unknown, by Levenberg-Marquardt on forward-mode Jacobians through the
solve (`identification.estimate.least_squares`, as `fit_table2`):

1. MTAPS: K, with B tied to it at the preset's ratio B / K = 0.075 s, to the +-1.2 deg
   band of Figs. 4 and 6 in both seas (two residuals). "Stabilises at +-x deg" is
   read literally: the largest |angle| of the four over the last third of the run
   (`band_deg`), which counts a sway's offset from zero as well as its half-range
   (the operators pull from one side, and shift the HMCLM's sway off zero); with the
   rigid clamp theta2 = theta1 and psi2 = psi1, and psi, driven by the roll, is the
   larger in both seas. The report gives the half-range (the amplitude) beside it. The band
   fixes K alone: an e-fold of B moves it about a thousandth as much as an e-fold of
   K (`kb_check` measures the ratio at the result), so B is not the band's to set,
   and the tie keeps the preset's damping time (B sets the initial sway's decay,
   which the report predicts rather than fits).
2. HMCLM: K_i = K_o, with K and B from step 1, to the +-0.5 deg band in both seas,
   the operators' pull capped at the safe force (239 N).

Each residual is (band - paper) / `BAND_SIGMA_DEG`. The calibration runs the smooth
law (`Params.smooth`, as every gradient-based fit here); the reported runs use the
exact law of the presets."""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from .._resources import label
from ..analysis import metrics as _metrics
from ..model.control import safety
from ..model.presets import sea_state
from .calibration import calibrate, read_calibration
from .inputs import (
    FULL,
    PAPER_SAFE_FORCE_N,
    SEAS,
    TABLE2_FIT,
    TUNED_TABLES,
    Settings,
    paper_numbers,
    prototype_tuned_gains,
    read_table2_fit,
    tuned_rows,
)
from .scenarios import (
    PROTOTYPE_RUNS,
    SCENARIOS,
    VARIANTS,
    _numbers_of,
    _prototype_summaries,
    _table2_numbers,
    full_scale_numbers,
    prototype_runs,
    run_batch,
    scenario_params,
    summaries,
    variant_runs,
)
from .sensitivity import sensitivity
from .table2 import paper_table2

# ---------------------------------------------------------------------------------
# The whole reproduction


def reproduce(settings: Settings = FULL, *, progress=sys.stderr) -> tuple[dict, dict]:
    """Run the reproduction. Returns (result, artefacts): `result` JSON-ready (the
    calibration, every run's summary, the numbers, the sensitivity), `artefacts` the
    trajectories the figures draw."""
    t0 = time.perf_counter()
    numbers = paper_numbers()
    fit = read_table2_fit()
    tuned = tuned_rows()
    if settings.calibrate:
        cal = calibrate(settings.duration_s, progress=progress)
    else:
        cal = read_calibration(settings.calibration_from)
        cal = {**cal, "read_from": label(settings.calibration_from)}
    gains = cal["gains"]
    if progress is not None:
        print(f"reproduce: {2 * len(SCENARIOS)} full-scale (calibrated and tuned gains), {len(PROTOTYPE_RUNS)} "
              "prototype runs and "
              f"{len(SCENARIOS) * sum(len(v.values) for v in VARIANTS if not v.static)} of the sensitivity, "
              f"{settings.duration_s:g} s each", file=progress, flush=True)
    main = scenario_params(gains)
    tuned_gains = lambda sea, control: tuned["rows"][(sea, control)]["gains"] if control != "none" else {}  # noqa: E731
    tuned_runs = scenario_params(tuned_gains)
    proto = prototype_runs(fit, prototype_tuned_gains())
    parts = variant_runs(gains, False)  # the continuous variants share the main runs' program
    n, k = len(main), 2 * len(main)
    m = k + len(proto)
    trajs, metrics = run_batch(main + tuned_runs + proto + [r for _, _, rs in parts for r in rs],
                               settings.duration_s)
    s = summaries(main, trajs[:n], metrics[:n])
    ts = summaries(tuned_runs, trajs[n:k], metrics[n:k])
    ps = _prototype_summaries(proto, trajs[k:m], metrics[k:m])
    sim = full_scale_numbers(s)
    sim.update(_table2_numbers(ps, trajs[k:m]))
    sim["safe_force"] = safety()["safe_force_N"]
    tuned_sim = full_scale_numbers(ts)
    tuned_sim.update(_table2_numbers(ps, trajs[k:m], "tuned"))  # no Fig. 11 range: tuned under Table 2's only
    sens = sensitivity(gains, sim, _numbers_of(parts, trajs[m:], metrics[m:]), settings.duration_s,
                       static=settings.static_variants, progress=progress)
    warnings = sorted({w for summ in [*s.values(), *ts.values(), *ps.values()] for w in summ["validity"]["warnings"]})
    result = {
        "schema_version": 1,
        "kind": "mtaps-jax reproduction",
        "settings": {"duration_s": settings.duration_s, "quick": not settings.calibrate,
                     "static_variants": settings.static_variants, "sway_plot_s": settings.sway_plot_s},
        "calibration": cal,
        "table2_fit": {"source": label(TABLE2_FIT), "fitted_values": fit["fitted_values"],
                       "cost": fit.get("cost"), "clamp": fit.get("clamp")},
        "tuned": {"source": tuned["source"], "prototype_source": label(TUNED_TABLES["prototype"]),
                  "table_winch_tau_s": tuned["winch_tau_s"],
                  "rows": {f"{sea}/{c}": r for (sea, c), r in tuned["rows"].items()},
                  "prototype_gains": prototype_tuned_gains()},
        "simulated": sim,
        "runs": {f"{sea}/{c}" + ("/sway" if sway else ""): summ for (sea, c, sway), summ in s.items()},
        "prototype_runs": {f"{sea}/{c}": summ for (sea, c), summ in ps.items()},
        "tuned_simulated": tuned_sim,
        "comparison": comparison(numbers, sim, tuned_sim),
        "inconsistencies": inconsistencies(numbers),
        "sensitivity": sens,
        "warnings": warnings,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    artefacts = {"full": {key: trajs[i] for i, key in enumerate(SCENARIOS)},
                 "prototype": {key: trajs[k + i] for i, key in enumerate(PROTOTYPE_RUNS)},
                 "summaries": s, "prototype_summaries": ps}
    return result, artefacts


# ---------------------------------------------------------------------------------
# Comparison and the paper's own inconsistencies


NOTES = {
    "band_mtaps": "calibrated: the largest steady |angle|; K fitted to both seas at once (B = 0.075 s x K: the band "
                  "hardly moves with B). psi follows the roll, 13 s in both seas, so it scales with the roll's "
                  "amplitude from ss3 to ss4 whatever the gains: one band for both seas cannot hold",
    "band_hmclm": "calibrated: K_i = K_o fitted with K and B fixed; the operators' pull is capped at the safe force, "
                  "and they pull from one side, which shifts the sway off zero: see the calibration",
    "reduction_mtaps": "prediction at the calibrated gains, from the amplitudes (half-ranges), mean over the four angles "
                       "and both seas (the tuned row: its ss4 gains are those the band allowed under the lagging winch "
                       "they were tuned for)",
    "reduction_hmclm": "prediction at the calibrated gains, mean over the four angles and both seas",
    "improvement": "prediction: the difference of the two mean reductions, percentage points",
    "settling_hmclm": "prediction at the assumed B / K: time after which theta2 and psi2 stay within 0.5 deg of the "
                      "same run from rest (the paper's criterion is not stated)",
    "settling_mtaps": "prediction, as above",
    "fig11_range": "prediction: the largest peak-to-peak range of the four angles over the last third, prototype "
                   "under Fig. 11's programme with the MTAPS ('within a 1.2 deg range' read as peak to peak)",
    "safe_force": "Eq. 32 with Table 1 and its safety factor 1.2 gives 239.0 N; 280 N is the tip limit "
                  "(286.8 N) with a factor of 1.02 (docs/model.md, section 5)",
}


def _note(key: str) -> str:
    if key == "table2_none_theta1":
        return ("fitted: K and the roll and pitch axes' heights to Table 2's eight amplitudes "
                "(mtaps_jax/resources/identified/prototype-table2.json)")
    if key.startswith(("table2_none_theta2", "table2_mtaps_theta2")):
        return "fitted; the rigid clamp gives theta2 = theta1, where the paper's differ"
    if key.startswith(("table2_none_", "table2_mtaps_")):
        return "fitted"
    if key.startswith("table2_reduction_"):
        return "follows from the fitted amplitudes; the paper's are whole percents of its amplitudes' ratios"
    return NOTES.get(key, "")


def comparison(numbers: dict, sim: dict, tuned: dict | None = None) -> list[dict]:
    """One row per paper number: its value, the simulator's at the calibrated gains
    (`sim`) and at the committed tables' tuned gains (`tuned`, the same scenarios), the
    difference (calibrated - paper), a note."""
    rows = []
    for key, num in numbers.items():
        v = sim.get(key)
        diff = None
        if isinstance(v, dict):
            diff = {k: None if x is None else x - num.value for k, x in v.items()}
        elif v is not None:
            diff = v - num.value
        t = None if tuned is None or key == "safe_force" else tuned.get(key)
        rows.append({"id": key, "kind": num.kind, "source": num.source, "paper": num.value, "unit": num.unit,
                     "simulated": v, "tuned": t, "difference": diff, "note": _note(key)})
    return rows


def inconsistencies(numbers: dict) -> list[dict]:
    """The paper's own inconsistencies, with the arithmetic, computed from the packaged paper/ tables and
    the package where they are numbers."""
    t2 = paper_table2()
    red = 100.0 * (1.0 - t2["mtaps"] / t2["none"])
    printed = [numbers[f"table2_reduction_{a}"].value for a in _metrics.ANGLES]
    sf = safety()
    a, b = numbers["reduction_mtaps"].value, numbers["reduction_hmclm"].value
    a_band, h_band = numbers["band_mtaps"].value, numbers["band_hmclm"].value
    seas = [sea_state(sea, "full-scale") for sea in SEAS]
    roll = [round(math.degrees(float(np.max(np.abs(np.asarray(x.amplitude)[0])))), 6) for x in seas]
    period = float(np.asarray(seas[0].period)[0, int(np.argmax(np.abs(np.asarray(seas[0].amplitude)[0])))])
    return [
        {"what": "Table 2's reductions against its amplitudes",
         "arithmetic": "100 (1 - with / without) = " + ", ".join(f"{x:.2f}" for x in red)
                       + " % (theta1, psi1, theta2, psi2) against the printed " + ", ".join(f"{x:g}" for x in printed)
                       + f" %; means {red[:2].mean():.1f} (ASPD), {red[2:].mean():.1f} (SBP), {red.mean():.1f} % overall "
                       f"against the printed {numbers['table2_reduction_aspd'].value:g}, "
                       f"{numbers['table2_reduction_sbp'].value:g}, {numbers['table2_reduction_mean'].value:g} % "
                       "(which average the printed whole percents; psi2's 90.72 % is printed as 90)"},
        {"what": "'about 10 %' improvement",
         "arithmetic": f"{b:g} - {a:g} = {b - a:.1f} percentage points; relative to the MTAPS's, "
                       f"{100 * (b - a) / a:.1f} %; the residual sway falls from {100 - a:.1f} to {100 - b:.1f} %, "
                       f"by a factor {(100 - a) / (100 - b):.2f}"},
        {"what": "Eq. 30 against Eq. 31",
         "arithmetic": "Eq. 30, m_h g L sin psi_h <= F cos psi_h H, is a lower bound on F; Eq. 31 states the upper "
                       "bound F <= m_h g L sin psi_h / (H cos psi_h), the condition for not tipping; the model uses "
                       "Eq. 31"},
        {"what": "280 N against Table 1",
         "arithmetic": f"slip (Eq. 29) {sf['slip_limit_N']:.1f} N, tip (Eq. 31) {sf['tip_limit_N']:.1f} N; the "
                       f"smaller over the safety factor {sf['safety_factor']:g} is {sf['safe_force_N']:.1f} N, not "
                       f"280 N (280 N is the tip limit over {sf['tip_limit_N'] / PAPER_SAFE_FORCE_N:.3f})"},
        {"what": "Fig. 11's excitation against Table 2's",
         "arithmetic": "Fig. 11: theta_1x = 4 sin(pi t/3), theta_1y = 3 sin(pi t/5) deg; Table 2 (said to "
                       "reorganise Fig. 11's data): 6 sin(pi t/5), 4 sin(pi t/6) deg. The two cannot be one record; "
                       "the prototype is run under each (stewart-fig11, stewart-table2)"},
        {"what": "Eq. 24's signs",
         "arithmetic": "for theta1' > 0 it sets F_1x = delta and F_4x = -K theta1 - B theta1' + F_1x, which for a "
                       "positive sway commands line K below its minimum (clipped away by Eq. 25), and it switches "
                       "on the rate's sign rather than the demanded force's; the model implements the stated intent "
                       "(docs/model.md, section 5)"},
        {"what": "Eq. 1 against Eq. 2",
         "arithmetic": "Eq. 1 puts P1 at x = L1 sin theta1, z = -L1 cos theta1 with no cos psi1: not on the sphere "
                       "of radius L1 when psi1 != 0: |P1 - D|^2 = L1^2 (1 + sin^2 psi1), the cable "
                       f"{100 * (math.sqrt(1 + math.sin(math.radians(10)) ** 2) - 1):.1f} % long at psi1 = 10 deg; "
                       "Eq. 2 is on it, and Eq. 1 is its small-psi form; the model uses Eq. 2"},
        {"what": "Eq. 21 adds a moment to forces",
         "arithmetic": "Eq. 21 sums forces (N) and F_ih L_ih (N m); it also writes the SBP's inertia about the "
                       "joint as (1/3) m2 L2^2, four times too small for L2 = l/2; the equations of motion are "
                       "derived afresh (docs/model.md, section 4)"},
        {"what": "The ASPD-SBP coupling Table 2 implies",
         "arithmetic": f"with the MTAPS Table 2's theta2 {t2['mtaps'][2]:g} deg is below theta1 {t2['mtaps'][0]:g} "
                       "deg: the SBP sways less than the ASPD that holds it, which a rigid clamp (theta2 = theta1) "
                       "and an elastic joint (theta2 lags, above theta1) both miss; the kinematics omit whatever "
                       "acts on the SBP itself (docs/identification.md, 'The joint')"},
        {"what": "Eq. 7's sign",
         "arithmetic": "Eq. 7 gives S's z as L_OH sin theta2y + L_MN sin beta2 sin theta2y where Eq. 6 has - for N, "
                       "breaking the symmetry the text states; the model mirrors N (docs/model.md, section 2)"},
        {"what": "One band for both seas",
         "arithmetic": f"the text gives +-{a_band:g} deg (MTAPS) and +-{h_band:g} deg (HMCLM) for Figs. 4 and 6 alike, "
                       f"but ss4's roll is {roll[1]:g} / {roll[0]:g} = {roll[1] / roll[0]:.2f} times ss3's at the same "
                       f"{period:g} s period, and psi follows the roll: in a model near linear at these angles, one set "
                       "of gains cannot give both seas the same band"},
        {"what": "Sea state 3's pitch",
         "arithmetic": "'the pitch amplitude is 1.2 with a period of 8 s' has no unit; read as 1.2 deg, as ss4's "
                       "1.8 deg"},
    ]
