"""The reproduction's report (`mtaps reproduce --out DIR`): its figures (matplotlib,
one per paper figure), `README.md` (the comparison, the calibration, Tables 1 and 2,
the paper's inconsistencies, the sensitivity) and `reproduction.json`, built in
memory from `paper.reproduce.reproduce` and then written, each file atomically."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..analysis import metrics as _metrics
from ..analysis.files import atomic_write
from ..model.control import safety
from ..model.presets import sea_state
from ..viz import animate as _animate
from ..viz import plots as _plot
from .inputs import LABEL as LABELS
from .inputs import SWAY_DEG, full_scale, paper_numbers
from .sensitivity import SENSITIVE

FIGURES = {
    "fig04-ss3-positioning.png": ("Fig. 4", 4),
    "fig05-ss3-areas.png": ("Fig. 5", 2),
    "fig06-ss4-positioning.png": ("Fig. 6", 4),
    "fig07-ss4-areas.png": ("Fig. 7", 2),
    "fig08-ss3-initial-sway.png": ("Fig. 8", 4),
    "fig09-ss4-initial-sway.png": ("Fig. 9", 4),
    "fig11-prototype-fig11.png": ("Fig. 11", 4),
    "fig12-prototype-table2.png": ("Fig. 12", 4),
    "table2-amplitudes.png": ("Table 2", 2),
}
"""Each figure the report writes: the paper's figure or table it stands beside, and
its number of axes."""
GIF = "lift.gif"
OUTPUTS = (*FIGURES, GIF, "README.md", "reproduction.json")



def _figure_bytes(result: dict, art: dict) -> dict[str, tuple[bytes, int]]:
    """{file: (PNG bytes, axes)} of every figure in `FIGURES`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numbers = paper_numbers()
    full, proto, s = art["full"], art["prototype"], art["summaries"]
    gains = result["calibration"]["gains"]
    g = f"K {gains['K']:.4g} N/rad, B {gains['B']:.4g} N s/rad, K_i = K_o {gains['Ki']:.3g} s/rad (calibrated)"
    bands = {f"paper MTAPS ±{numbers['band_mtaps'].value:g}°": numbers["band_mtaps"].value,
             f"paper HMCLM ±{numbers['band_hmclm'].value:g}°": numbers["band_hmclm"].value}
    out = {}
    captured = []

    real_png = _plot._png

    def grab(fig):  # count the axes of the figure each plot function draws
        captured.append(len(fig.axes))
        return real_png(fig)

    _plot._png = grab
    try:
        for sea, n_pos, n_area, n_sway in (("ss3", "04", "05", "08"), ("ss4", "06", "07", "09")):
            runs = {LABELS[c]: full[(sea, c, False)] for c in ("none", "mtaps", "hmclm")}
            out[f"fig{n_pos}-{sea}-positioning.png"] = _plot.time_histories_png(
                runs, f"Full scale, {sea}, positioning from rest: uncontrolled, MTAPS, HMCLM\n{g}", bands=bands)
            out[f"fig{n_area}-{sea}-areas.png"] = _plot.areas_png(
                {LABELS[c]: full[(sea, c, False)] for c in ("mtaps", "hmclm")},
                f"Full scale, {sea}: paths in the crane frame's x2-y2 plane and projected areas, MTAPS against HMCLM")
            marks = {f"{LABELS[c]} settled, {_cell(s[(sea, c, True)]['transient_settling_s'])} s":
                     s[(sea, c, True)]["transient_settling_s"] for c in ("mtaps", "hmclm")}
            marks.update({f"paper: HMCLM {numbers['settling_hmclm'].value:g} s": numbers["settling_hmclm"].value,
                          f"paper: MTAPS {numbers['settling_mtaps'].value:g} s": numbers["settling_mtaps"].value})
            out[f"fig{n_sway}-{sea}-initial-sway.png"] = _plot.time_histories_png(
                {LABELS[c]: full[(sea, c, True)] for c in ("mtaps", "hmclm")},
                f"Full scale, {sea}, {SWAY_DEG:g}° initial sway: MTAPS against HMCLM\n{g}", marks=marks,
                until=result["settings"]["sway_plot_s"])
        half = numbers["fig11_range"].value / 2
        out["fig11-prototype-fig11.png"] = _plot.time_histories_png(
            {LABELS[c]: proto[("stewart-fig11", c)] for c in ("none", "mtaps")},
            "Prototype, Fig. 11's programme (4 sin(πt/3), 3 sin(πt/5) deg), Table 2 fit's parameters",
            bands={f"paper: within a {numbers['fig11_range'].value:g}° range (±{half:g}°)": half})
        out["fig12-prototype-table2.png"] = _plot.time_histories_png(
            {LABELS[c]: proto[("stewart-table2", c)] for c in ("none", "mtaps")},
            "Prototype, Table 2's programme (6 sin(πt/5), 4 sin(πt/6) deg), with and without the MTAPS")
        paper = {c: [numbers[f"table2_{c}_{a}"].value for a in _metrics.ANGLES] for c in ("none", "mtaps")}
        sim = {c: [result["simulated"][f"table2_{c}_{a}"] for a in _metrics.ANGLES] for c in ("none", "mtaps")}
        out["table2-amplitudes.png"] = _plot.amplitudes_png(
            {LABELS[c]: paper[c] for c in paper}, {LABELS[c]: sim[c] for c in sim},
            "Table 2: steady amplitudes, the paper's against the prototype's (fitted)")
    finally:
        _plot._png = real_png
        plt.close("all")
    return {name: (data, axes) for (name, data), axes in zip(out.items(), captured)}


def _esc(text: str) -> str:
    """Text for a Markdown table's cell: its pipes escaped."""
    return text.replace("|", "\\|")


SIGNED = "+.2f"
"""The format of a difference or a change."""


def _cell(v, spec: str = ".3g") -> str:
    """A number, or {sea: number}, as the report writes it: `spec` its format, "n/a"
    for a missing one."""
    if v is None:
        return "n/a"
    if isinstance(v, dict):
        return "; ".join(f"{k} {_cell(x, spec)}" for k, x in v.items())
    return format(v, spec)


def markdown(result: dict) -> str:
    """The report's README.md, from `result` alone (reproduction.json)."""
    cal, settings = result["calibration"], result["settings"]
    g = cal["gains"]
    lines = ["# The paper reproduced", ""]
    lines += [
        "Sun et al., \"Human-machine cooperative marine lifting of slender-beam payload with a multi-tagline "
        "anti-sway and positioning system\", against this simulator. Written by `mtaps reproduce"
        + (" --quick" if settings["quick"] else "") + f"` in {result['wall_s']:.0f} s"
        + (" (the `--quick` settings: 30 s runs and the committed calibration; its numbers are not the comparison, "
           "see the full run's report)" if settings["quick"] else "") + ".",
        "",
        "The paper publishes no time series and no full-scale gains. So the full-scale gains are calibrated to the "
        "two sway bands it reports, and everything else is predicted at them; the prototype's parameters are those "
        f"fitted to its Table 2 (`{result['table2_fit']['source']}`). Every number the paper reports is read from "
        "`mtaps_jax/resources/paper/paper_numbers.csv`. The gains of the committed gain table "
        f"(`{result['tuned']['source']}`) are shown "
        "beside them as what the simulator can do beyond the paper.",
        "",
        f"Every run: the full-scale (or prototype) preset, the rigid clamp, ideal winches, the exact law, "
        f"{settings['duration_s']:g} s, the steady state taken over its last third.",
        "",
        "## In short",
        "",
        *[f"- {t}" for t in _in_short(result)],
        "",
        "## Calibration",
        "",
        "| step | free | start | calibrated | SE | band ss3 (deg) | band ss4 (deg) | target | cost | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for step in ("mtaps", "hmclm"):
        c = cal[step]
        e = c["estimate"]
        tied = ", ".join(f"{k} = {v['factor']:g} x {v['to']}" for k, v in c["tied"].items())
        note = ("at the search range's top: the band cannot be reached" if c["at_bound"] else "")
        se = "n/a (at a bound)" if c["at_bound"] else f"{e['se']:.2g}"
        lines.append(f"| {step.upper()} | {c['free']} ({tied}) | {cal['start'][c['free']]:.4g} | {e['value']:.4g} "
                     f"{e['unit']} | {se} | {c['band_deg']['ss3']:.3f} | {c['band_deg']['ss4']:.3f} | "
                     f"±{c['target_band_deg']:g} | {c['cost']:.3g} | {note} |")
    kb = cal.get("kb_check")
    lines += ["", f"The band is {cal['mtaps']['rule']}; each residual is (band - paper) / {cal['mtaps']['sigma_deg']:g} deg "
              f"(the figures print one decimal). Calibrated gains: K = {g['K']:.4g} N/rad, B = {g['B']:.4g} N s/rad, "
              f"K_i = K_o = {g['Ki']:.3g} s/rad (smooth law, {cal['duration_s']:g} s runs, "
              f"{cal.get('elapsed_s', 'n/a')} s)."]
    if kb:
        r = kb["b_over_k_effect"]
        lines += ["", f"Why B is tied to K: at the calibrated gains an e-fold of B moves the MTAPS band "
                  f"{r['ss3']:.2g} (ss3) and {r['ss4']:.2g} (ss4) times as much as an e-fold of K (the Jacobian's "
                  f"singular values {kb['singular_values'][0]:.3g} and {kb['singular_values'][1]:.2g}): the band "
                  "fixes K and says nothing of B, which is kept at the preset's B / K = 0.075 s."]
    for step in ("mtaps", "hmclm"):
        for w in ([] if cal[step]["at_bound"] else cal[step].get("warnings", [])):
            lines.append(f"\n**Warning ({step}):** {w}")
    lines += ["", "## Every number the paper reports", "",
              "Kind: *calibrated* (the gains are set to meet it), *fitted* (the prototype's parameters are fitted to it), "
              "*prediction* (nothing is fitted to it). Simulated: at the calibrated gains (full scale) or the Table 2 "
              "fit (prototype). Tuned: the committed gain tables' gains run in the same scenarios (ideal winches, as "
              "the paper's): at full scale each sea's MTAPS and joint HMCLM rows of "
              f"`{result['tuned']['source']}`, on the prototype the MTAPS row of "
              f"`{result['tuned']['prototype_source']}` (it tunes no operators there).", "",
              "| number | source | kind | paper | simulated | tuned | simulated - paper | note |",
              "|---|---|---|---|---|---|---|---|"]
    for row in result["comparison"]:
        lines.append(f"| {row['id']} | {row['source']} | {row['kind']} | {row['paper']:g} {row['unit']} | "
                     f"{_cell(row['simulated'])} | {_cell(row['tuned'])} | {_cell(row['difference'], SIGNED)} | "
                     f"{_esc(row['note'])} |")
    lines += ["", "## Figures", ""]
    captions = _captions(result)
    for name, (paper_fig, _) in FIGURES.items():
        lines += [f"### {paper_fig}: {captions[name][0]}", "", f"![{paper_fig}]({name})", "", captions[name][1], ""]
    lines += ["### The lift", "", f"![the lift]({GIF})", "",
              f"Full scale, ss3, the first {result['settings']['sway_plot_s']:g} s from the {SWAY_DEG:g}° initial "
              "sway: uncontrolled (left) beside the HMCLM (right), in the earth frame; each tagline coloured by its "
              "tension within its band. "
              "`mtaps animate RUN.csv [RUN2.csv] --out lift.gif` draws any `mtaps simulate --csv` output.", ""]
    lines += _table1(result) + _table2(result) + _inconsistencies(result) + _sensitivity(result)
    lines += ["## How far to trust this", ""] + [f"- {t}" for t in _trust(result)] + [""]
    if result["warnings"]:
        lines += ["## Warnings", ""] + [f"- **{w}**" for w in result["warnings"]] + [""]
    return "\n".join(lines) + "\n"


AGREE = {"deg": 0.1, "s": 1.0, "%": 1.0}
"""What the report calls agreement with a paper number, by unit: a tenth of a degree
(the figures' one decimal, Table 2's stated sigma), a second (the paper's 'about
10 s', 'within 5 s'), a percentage point."""


def _agrees(v, paper: float, unit: str) -> bool:
    vals = list(v.values()) if isinstance(v, dict) else [v]
    return all(x is not None and abs(x - paper) <= AGREE[unit] for x in vals)


def _verdict(v, paper: float, unit: str) -> str:
    return "agrees" if _agrees(v, paper, unit) else "differs"



def _roll_ratio() -> float:
    """ss4's roll amplitude over ss3's (the presets' seas)."""
    amp = [float(np.max(np.abs(np.asarray(sea_state(sea, "full-scale").amplitude)[0]))) for sea in ("ss3", "ss4")]
    return amp[1] / amp[0]


def _in_short(result: dict) -> list[str]:
    """The findings, each verdict computed from the numbers (`AGREE`)."""
    sim, n = result["simulated"], paper_numbers()
    cal = result["calibration"]
    bk = [r for r in result["sensitivity"] if r["name"] == "B_per_K" and r["delta"] is not None]
    out = []
    for key, word in (("settling_hmclm", "within"), ("settling_mtaps", "about")):
        control = key.split("_")[1].upper()
        verdict = ("agrees with the paper's within" if _agrees(sim[key], n[key].value, "s")
                   else "is further than") + f" {AGREE['s']:g} s"
        moves = "; ".join(f"{_cell(r['delta'][key], SIGNED)} s at B / K = {r['value']:g} s" for r in bk)
        out.append(f"**{control}'s settling from the {SWAY_DEG:g}° sway (Figs. 8, 9) {verdict}:** "
                   f"{_cell(sim[key])} s (paper: {word} {n[key].value:g} s). It is a prediction at the assumed "
                   f"B / K = {result['calibration']['mtaps']['tied']['B']['factor']:g} s" + (f" ({moves})" if moves else "")
                   + ".")
    t2 = max(abs(sim[f"table2_{c}_{a}"] - n[f"table2_{c}_{a}"].value) for c in ("none", "mtaps") for a in _metrics.ANGLES)
    out.append(f"**Table 2 (fitted):** the prototype's amplitudes within {t2:.2f}° of the paper's (its stated "
               f"sigma {AGREE['deg']:g}°: {'agrees' if t2 <= AGREE['deg'] else 'differs'}); mean reduction "
               f"{sim['table2_reduction_mean']:.1f} % against {n['table2_reduction_mean'].value:g} %.")
    inside = sim["fig11_range"] <= n["fig11_range"].value
    out.append(f"**Fig. 11 (prediction):** under its programme the MTAPS keeps the prototype's angles within a "
               f"{sim['fig11_range']:.2f}° range, {'inside' if inside else 'outside'} the paper's "
               f"{n['fig11_range'].value:g}°.")
    out.append(f"**The MTAPS band (calibrated):** {_cell(sim['band_mtaps'])}° against ±{n['band_mtaps'].value:g}° "
               f"in both seas: psi follows the roll, {_roll_ratio():.2f} times larger in ss4 at the same period, "
               "so one set of gains cannot give both seas one band; the fit splits the misfit.")
    h = cal["hmclm"]
    out.append(f"**The HMCLM band (calibrated):** {_cell(sim['band_hmclm'])}° against ±{n['band_hmclm'].value:g}°"
               + (f", with K_i = K_o at the top of its range ({h['bounds'][1]:g} s/rad)" if h["at_bound"] else "")
               + f". The operators, capped at {sim['safe_force']:.0f} N (Table 1), pull from one side only: they "
               f"narrow the sway's half-range to {_cell(sim['half_range_hmclm'])}° (MTAPS "
               f"{_cell(sim['half_range_mtaps'])}°) but shift it off zero by {_cell(sim['offset_hmclm'])}°.")
    out.append(f"**The mean reductions (prediction):** {sim['reduction_mtaps']:.1f} % (MTAPS) and "
               f"{sim['reduction_hmclm']:.1f} % (HMCLM) against {n['reduction_mtaps'].value:g} % and "
               f"{n['reduction_hmclm'].value:g} %; the improvement {sim['improvement']:.1f} points against the "
               f"paper's 'about {n['improvement'].value:g} %' "
               f"({_verdict(sim['improvement'], n['improvement'].value, '%')} by more than {AGREE['%']:g} point).")
    smaller = [sea for sea in ("ss3", "ss4") if sim["area_hmclm"][sea]["sbp"] < sim["area_mtaps"][sea]["sbp"]]
    out.append(f"**The SBP's projected area (Figs. 5, 7) is smaller with the HMCLM in "
               f"{' and '.join(smaller) if smaller else 'neither sea'}** (the paper: smaller).")
    for r in result["sensitivity"]:
        if r["numbers"] is not None and not r["numbers"]["valid"]:
            out.append(f"**Moved to {r['label']} = {r['value']:g} {r['unit']}, runs leave the model** "
                       f"({', '.join(r['numbers']['invalid_runs'])}; see the sensitivity).")
    return out


def _captions(result: dict) -> dict:
    sim, n = result["simulated"], paper_numbers()
    out = {}
    for sea, a, b, c in (("ss3", "04", "05", "08"), ("ss4", "06", "07", "09")):
        out[f"fig{a}-{sea}-positioning.png"] = (
            f"positioning under {sea}",
            f"Look at the steady sway against the paper's dashed bands: the largest |angle| is "
            f"{sim['band_mtaps'][sea]:.2f}° with the MTAPS and {sim['band_hmclm'][sea]:.2f}° with the HMCLM, whose "
            f"sway is off zero by {sim['offset_hmclm'][sea]:.2f}°.")
        area = {c_: sim[f"area_{c_}"][sea]["sbp"] for c_ in ("mtaps", "hmclm")}
        out[f"fig{b}-{sea}-areas.png"] = (
            f"projected areas under {sea}",
            f"Look at the SBP's hull: {area['hmclm']:.3g} m² with the HMCLM against {area['mtaps']:.3g} m² with the "
            "MTAPS (the paper: smaller with the HMCLM).")
        st = {c_: sim[f"settling_{c_}"][sea] for c_ in ("mtaps", "hmclm")}
        out[f"fig{c}-{sea}-initial-sway.png"] = (
            f"the {SWAY_DEG:g}° initial sway under {sea}",
            f"Look at the coloured dotted lines: the sway is within 0.5° of the run from rest after "
            f"{_cell(st['mtaps'])} s (MTAPS) and {_cell(st['hmclm'])} s (HMCLM); the grey lines are the paper's about "
            f"{n['settling_mtaps'].value:g} s and {n['settling_hmclm'].value:g} s.")
    out["fig11-prototype-fig11.png"] = (
        "the prototype under Fig. 11's programme",
        f"Look at the MTAPS curves inside the dashed band: their largest peak-to-peak range is "
        f"{sim['fig11_range']:.2f}° (the paper: within a {n['fig11_range'].value:g}° range).")
    out["fig12-prototype-table2.png"] = (
        "the prototype with and without the MTAPS under Table 2's programme",
        f"Look at the steady sway: mean reduction {sim['table2_reduction_mean']:.1f} % (the paper: "
        f"{n['table2_reduction_mean'].value:g} %).")
    p_t = [n[f"table2_mtaps_{a}"].value for a in ("theta1", "theta2")]
    out["table2-amplitudes.png"] = (
        "Table 2's amplitudes",
        f"Look at theta2 against theta1 with the MTAPS: the paper's differ ({p_t[1]:g}° and {p_t[0]:g}°), the rigid "
        "clamp's cannot.")
    return out


def _table1(result: dict) -> list[str]:
    sf = safety()
    n = paper_numbers()["safe_force"]
    return ["## Table 1: the operator's limits", "",
            "| limit | equation | simulator (Table 1's values) | paper |", "|---|---|---|---|",
            f"| slip | Eq. 29 | {sf['slip_limit_N']:.1f} N | |",
            f"| tip | Eq. 31 | {sf['tip_limit_N']:.1f} N | |",
            f"| safe force | Eq. 32 over the safety factor {sf['safety_factor']:g} | {sf['safe_force_N']:.1f} N | "
            f"about {n.value:g} N |", ""]


def _table2(result: dict) -> list[str]:
    sim, n = result["simulated"], paper_numbers()
    lines = ["## Table 2", "", "| angle | paper, none | simulated, none | paper, MTAPS | simulated, MTAPS | "
             "paper reduction | simulated reduction |", "|---|---|---|---|---|---|---|"]
    for a in _metrics.ANGLES:
        lines.append(f"| {a} | {n[f'table2_none_{a}'].value:g} | {sim[f'table2_none_{a}']:.2f} | "
                     f"{n[f'table2_mtaps_{a}'].value:g} | {sim[f'table2_mtaps_{a}']:.2f} | "
                     f"{n[f'table2_reduction_{a}'].value:g} % | {sim[f'table2_reduction_{a}']:.1f} % |")
    fv = result["table2_fit"]["fitted_values"]
    lines += ["", "The prototype's parameters: " + ", ".join(f"{k} = {v:.4g}" for k, v in fv.items())
              + f" from the committed Table 2 fit (cost {result['table2_fit']['cost']:.3g} over 8 amplitudes at "
              "sigma 0.1 deg; `mtaps identify --table2`), the rigid clamp. The amplitudes here are read on the "
              "metrics' grid with the exact law; the fit read them at 20 Hz with the smooth law (within 0.01 deg).", ""]
    return lines


def _inconsistencies(result: dict) -> list[str]:
    lines = ["## The paper's own inconsistencies", "",
             "Flagged as the paper's, not counted as model error.", ""]
    lines += [f"- **{x['what']}.** {x['arithmetic']}." for x in result["inconsistencies"]]
    return lines + [""]


def _sensitivity(result: dict) -> list[str]:
    lines = ["## Sensitivity to what the paper does not give", "",
             "Each value moved alone over its plausible range at the calibrated gains (not recalibrated): the change "
             "of each reproduced number from the nominal run (bands in deg per sea, reductions and the improvement in "
             "percentage points, settling in s per sea).", "",
             "| value | nominal | moved to | " + " | ".join(SENSITIVE) + " | why uncertain |",
             "|---|---|---|" + "---|" * len(SENSITIVE) + "---|"]
    invalid = []
    for row in result["sensitivity"]:
        nominal = f"{row['nominal']:g}" if row["nominal"] is not None else (
            "rigid clamp" if row["name"] == "kappa" else "unlimited")
        if row["delta"] is None:
            cells = ["not run in --quick"] * len(SENSITIVE)
        elif not row["numbers"]["valid"]:
            cells = ["leaves the model"] * len(SENSITIVE)
            invalid.append(row)
        else:
            cells = [_cell(row["delta"][k], SIGNED) for k in SENSITIVE]
        lines.append(f"| {row['label']} ({row['unit']}) | {nominal} | {row['value']:g} | " + " | ".join(cells)
                     + f" | {_esc(row['why'])} |")
    for row in invalid:
        lines += ["", f"**{row['label']} = {row['value']:g} {row['unit']}: runs leave the model** "
                  f"({', '.join(row['numbers']['invalid_runs'])}), so the row's numbers mean nothing:"] + [
                  f"- {w}" for w in row["numbers"]["warnings"]]
    return lines + [""]


def _trust(result: dict) -> list[str]:
    cal, sim = result["calibration"], result["simulated"]
    n = paper_numbers()
    out = [f"The MTAPS band is calibrated to {_cell(cal['mtaps']['band_deg'])}°, not to the paper's "
           f"±{n['band_mtaps'].value:g}° in each sea; the predictions at these gains inherit that compromise."]
    h = cal["hmclm"]
    if h["at_bound"]:
        out.append(f"The HMCLM band is out of reach: K_i = K_o stops at the search range's top ({h['bounds'][1]:g} "
                   f"s/rad), where the band is {_cell(h['band_deg'])}° against ±{n['band_hmclm'].value:g}° and "
                   f"the operators' pull sits at the {sim['safe_force']:.0f} N safe force "
                   f"{_cell({s: v['saturation_pct'] for s, v in sim['operator_hmclm'].items()})} % of the time: "
                   "the HMCLM predictions here are those of operators pulling as hard as they safely can; the "
                   "gain's standard error means nothing at a bound.")
    out.append("The settling times are predictions at the assumed B / K (the band does not fix B); the "
               "sensitivity table's B / K row says how far they move with it.")
    out.append("Predictions are only as good as the values the paper does not give; the sensitivity table says "
               "which of them move which number, and by how much.")
    if result["settings"]["quick"]:
        out.append(f"**These are the --quick settings' numbers ({result['settings']['duration_s']:g} s runs): do not "
                   "compare them with the paper.**")
    return out


def write(out_dir, result: dict, art: dict, *, force: bool, frames: int, progress=None,
          started: float | None = None) -> list[Path]:
    """Build every output in memory, then write each atomically into `out_dir`;
    `started` (`time.perf_counter()` when the reproduction began) makes the report's
    wall time the whole command's."""
    out_dir = Path(out_dir)
    figures = _figure_bytes(result, art)
    result["figures"] = {name: {"paper": FIGURES[name][0], "axes": axes} for name, (_, axes) in figures.items()}
    gains = result["calibration"]["gains"]
    if progress is not None:
        print(f"reproduce: drawing {frames} frames of the lift", file=progress, flush=True)
    scenes = [_animate.scene_of_trajectory(full_scale(gains, "ss3", c), art["full"][("ss3", c, True)], label)
              for c, label in (("none", "uncontrolled"), ("hmclm", "HMCLM"))]
    gif = _animate.gif(scenes, frames=frames, until=result["settings"]["sway_plot_s"])
    result["animation"] = {"file": GIF, "frames": _animate.gif_frames(gif), "bytes": len(gif),
                           "runs": ["ss3 uncontrolled", "ss3 HMCLM"], "from_deg": SWAY_DEG,
                           "until_s": result["settings"]["sway_plot_s"]}
    if started is not None:
        result["wall_s"] = round(time.perf_counter() - started, 1)
    text = markdown(result)
    data = {**{name: png for name, (png, _) in figures.items()}, GIF: gif, "README.md": text,
            "reproduction.json": json.dumps(result, indent=1, allow_nan=False, default=_plain) + "\n"}
    return [atomic_write(out_dir / name, blob, force=force) for name, blob in data.items()]


def _plain(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"{type(x).__name__} is not JSON-ready")
