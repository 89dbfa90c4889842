"""A gain table's files: its rows as CSV (`table_csv`) and Markdown
(`table_markdown`, with the targets a row missed), a Pareto sweep's points as CSV
and a plot, and a row's convergence plot; matplotlib is imported inside the
functions that draw."""

from __future__ import annotations

import csv
import io

from ..analysis import metrics as _metrics
from ..viz.plots import _png

PARETO_FIGURES = ("reduction_mean_pct", "transient_settling_s", "line_swing_pct", "peak_tension_max_N",
                  "peak_operator_N", "operator_mean_N")
"""The nominal figures of each Pareto point (`nominal_figures`)."""


def missed_targets(sea: str, nom: dict, w: dict, targets: dict) -> str:
    """The targets (`targets`: nominal_reduction_pct per sea, worst_reduction_pct,
    settling_s) a row misses, in words ('' when none)."""
    out = []
    want = targets.get("nominal_reduction_pct", {}).get(sea)
    if want is not None and (nom["reduction_mean_pct"] is None or nom["reduction_mean_pct"] < want):
        out.append(f"nominal reduction {_f(nom['reduction_mean_pct'])} < {want:g} %")
    want = targets.get("worst_reduction_pct")
    if want is not None and (w["worst_reduction_mean_pct"] is None or w["worst_reduction_mean_pct"] < want):
        out.append(f"worst reduction {_f(w['worst_reduction_mean_pct'])} < {want:g} %")
    want = targets.get("settling_s")
    s = w["worst_transient_settling_s"]
    if want is not None and (s is None or s > want):
        out.append(f"worst settling {'not settled' if s is None else f'{s:.2f} s'} > {want:g} s")
    return "; ".join(out)


def gains_text(gains: dict) -> str:
    return ", ".join(f"{g} {v:.4g}" for g, v in gains.items() if v is not None)


# --- the table's files ---

TABLE_COLUMNS = (
    "preset", "control", "kind", "sea", "m2", "sbp_length", "K", "B", "Ki", "Ko", "winch_tau_s", "winch_rate_N_per_s",
    *[f"amplitude_{n}_deg" for n in _metrics.ANGLES], *[f"reduction_{n}_pct" for n in _metrics.ANGLES],
    "reduction_mean_pct", "reduction_significant_mean_pct", "line_swing_pct", "transient_settling_s", "sbp_area_m2",
    "sbp_area_none_m2", *[f"peak_tension_{n}_N" for n in "FNSK"], *[f"headroom_{n}_N" for n in "FNSK"],
    "peak_operator_N", "operator_margin_N", "min_cable_ratio", "saturation_tension_pct", "transient_band_pct",
    "transient_operator_pct",
    "worst_reduction_mean_pct", *[f"worst_reduction_{n}_pct" for n in _metrics.ANGLES], "median_reduction_mean_pct",
    "worst_transient_settling_s", "worst_area_ratio", "worst_headroom_N", "worst_operator_margin_N",
    "worst_min_cable_ratio", "worst_transient_band_pct", "worst_transient_operator_pct",
    "ideal_reduction_mean_pct", "ideal_transient_settling_s", "ideal_worst_reduction_mean_pct",
    "ideal_worst_transient_settling_s", "violated", "targets_missed",
    "p_band", "p_band_hi", "p_operator", "p_operator_hi", "p_slack", "p_slack_hi", "crossing_check",
)
"""The table's columns; the `p_*` and `crossing_check` ones are a statistical row's
(`tuning.table.exceedance_columns`), empty in a deterministic one."""


def table_csv(records) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in records:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in TABLE_COLUMNS})
    return buf.getvalue()


def _g(x):
    return "-" if x is None else f"{x:.3g}"


def _f(x, digits=1):
    return "-" if x is None else f"{x:.{digits}f}"


def table_markdown(records, doc: dict) -> str:
    """The table for people: the gains, the nominal and worst reductions, settling,
    headroom and margins, the ideal winch beside, and what a row violates or misses."""
    lines = [
        f"# Gain table: {doc['preset']}",
        "",
        f"Winch lag {doc['winch_tau_s']:g} s, rate limit {doc['winch_rate_N_per_s']:.4g} N/s; robust batch "
        f"{doc['members']} members, verification {doc['verify_members']} new members of {doc['verify_duration_s']:g} s; "
        f"risk {doc['risk']}; seed {doc['seed']}. Reductions of the amplitude (half of max - min over the last third) "
        "against the uncontrolled run; settling of the initial sway to within 0.5 deg of the run from rest.",
        "",
        "| sea | control | row | m2 kg | K N/rad | B N s/rad | Ki s/rad | Ko s/rad | reduction % nominal "
        "(theta1, psi1, theta2, psi2) | mean | worst | settling s nominal / worst | line headroom N worst | "
        "operator margin N worst | ideal winch: mean, worst % | status |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        red = ", ".join(_f(r[f"reduction_{n}_pct"]) for n in _metrics.ANGLES)
        status = "; ".join(x for x in ("VIOLATED: " + r["violated"] if r["violated"] else "",
                                       "fallback: " + r["fallback"] if r.get("fallback") else "",
                                       "misses: " + r["targets_missed"] if r["targets_missed"] else "") if x) or "ok"
        lines.append(
            f"| {r['sea']} | {r['control']} | {r['kind']} | {r['m2']:g} | {r['K']:.4g} | {r['B']:.4g} | "
            f"{_g(r['Ki'])} | {_g(r['Ko'])} | "
            f"{red} | {_f(r['reduction_mean_pct'])} | {_f(r['worst_reduction_mean_pct'])} | "
            f"{_f(r['transient_settling_s'], 2)} / {_f(r['worst_transient_settling_s'], 2)} | "
            f"{_f(r['worst_headroom_N'], 0)} | {_f(r['worst_operator_margin_N'], 0)} | "
            f"{_f(r['ideal_reduction_mean_pct'])}, {_f(r['ideal_worst_reduction_mean_pct'])} | {status} |"
        )
    stat = [r for r in records if r.get("exceedance")]
    if stat:
        e = stat[0]["exceedance"]
        lines += ["", f"Statistical constraints (irregular seas): each constraint's probability of at least one "
                  f"exceedance in {e['exposure_s']:g} s at most {e['exceedance_probability']:g}, estimated from the "
                  "verification members' moments (Rice with the Hermite correction; 95 % interval over the members), "
                  "and the crossing check (counted against estimated crossings at the highest level with 50 or more):",
                  "", "| sea | row | p band [95 %] | p operator [95 %] | p slack [95 %] | crossing check |",
                  "|---|---|---|---|---|---|"]
        for r in stat:
            ex = r["exceedance"]
            cells = " | ".join(f"{ex['probability'][c]:.2g} [{ex['probability_ci'][c][0]:.2g}, "
                               f"{ex['probability_ci'][c][1]:.2g}]" for c in ("band", "operator", "slack"))
            lines.append(f"| {r['sea']} | {r['kind']} | {cells} | {r['crossing_check']} |")
    lines += ["", "Each row's wall time (s): screen, refine, verify, nominal figures:", ""]
    for r in records:
        st = r["stages_s"]
        lines.append(f"- {r['sea']} {r['kind']}: {st['screen_s']:.0f}, {st['refine_s']:.0f}, {st['verify_s']:.0f}, "
                     f"{st['nominal_s']:.0f}")
    lines += ["", "Winch sensitivity (nominal mean reduction % and settling s, at each lag, the row's gains):", ""]
    taus = [s["winch_tau_s"] for s in records[0]["winch_sweep"]] if records else []
    lines.append("| sea | row | " + " | ".join(f"tau {t:g} s" for t in taus) + " |")
    lines.append("|---|---|" + "---|" * len(taus))
    for r in records:
        cells = " | ".join(f"{_f(s['reduction_mean_pct'])} %, {_f(s['transient_settling_s'], 2)} s"
                           for s in r["winch_sweep"])
        lines.append(f"| {r['sea']} | {r['kind']} | {cells} |")
    return "\n".join(lines) + "\n"


PARETO_COLUMNS = ("sea", "kind", "m2", "term", "weight", "K", "B", "Ki", "Ko", "robust_objective", "robust_feasible",
                  *PARETO_FIGURES)


def pareto_csv(records) -> str:
    """Every row's Pareto points, one line each (`pareto_points`)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PARETO_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in records:
        for pt in r.get("pareto") or ():
            row = {"sea": r["sea"], "kind": r["kind"], "m2": r["m2"], **pt}
            w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in PARETO_COLUMNS})
    return buf.getvalue()


def pareto_png(records) -> bytes:
    """Mean reduction against the lines' tension swing, against the transient settling
    time and, for HMCLM rows, against the operators' peak pull, each point labelled
    by the swept term's weight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.8))
    xs = (("line_swing_pct", "lines' tension swing (RMS about the mean), % of the band"),
          ("transient_settling_s", "transient settling, s (nominal)"), ("peak_operator_N", "operators' peak pull, N"))
    terms = set()
    for r in records:
        pts = r.get("pareto") or []
        if not pts:
            continue
        terms.update(p["term"] for p in pts)
        label = f"{r['sea']} {r['kind']}"
        color = None
        for ax, (key, _) in zip(axes, xs):
            if key == "peak_operator_N" and r["control"] != "hmclm":
                continue
            kept = [p for p in pts if p.get(key) is not None]
            line, = ax.plot([p[key] for p in kept], [p["reduction_mean_pct"] for p in kept], "o-", label=label,
                            color=color)
            color = line.get_color()
            for p in kept:
                ax.annotate(f"{p['weight']:g}", (p[key], p["reduction_mean_pct"]), fontsize=7)
    for ax, (_, xlabel) in zip(axes, xs):
        ax.set_xlabel(xlabel)
        ax.set_ylabel("mean reduction, % (nominal)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"labels: {', '.join(sorted(terms))} weight", fontsize=8)
    fig.tight_layout()
    return _png(fig)


def convergence_png(records) -> bytes:
    """Objective and constraint violation against iteration, one panel pair per row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(records))
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 5.0), squeeze=False, sharex="col")
    for j, r in enumerate(records):
        for k, hist in enumerate(r["history"]):
            it = [h["iteration"] for h in hist]
            axes[0, j].plot(it, [h["objective"] for h in hist], label=f"start {k + 1}")
            axes[1, j].plot(it, [max(h["violation"], 1e-6) for h in hist])
        axes[0, j].set_title(f"{r['sea']} {r['kind']}", fontsize=9)
        axes[1, j].set_yscale("log")
        axes[1, j].set_xlabel("iteration")
    axes[0, 0].set_ylabel("objective (smooth law)")
    axes[1, 0].set_ylabel("constraint violation")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)
