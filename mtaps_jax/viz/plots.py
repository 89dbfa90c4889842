"""Plots: time histories in the style of the paper's Fig. 4, and an identification's
measured-against-simulated records and correlation matrix."""

from __future__ import annotations

import io

import numpy as np

from ..analysis.metrics import _window, hull_area
from ..identification.quality import ACF_BAND_Z, autocorrelation, ljung_box

LABELS = (r"$\theta_1$ (ASPD, in-plane)", r"$\psi_1$ (ASPD, out-of-plane)",
          r"$\theta_2$ (SBP, in-plane)", r"$\psi_2$ (SBP, out-of-plane)")


def time_histories_png(runs: dict, title: str = "", *, bands: dict | None = None, marks: dict | None = None,
                       until: float | None = None) -> bytes:
    """PNG bytes of the four swing angles (deg) against time for each named run.

    `runs` maps a label (e.g. "none", "mtaps") to a `Trajectory`; `bands` a label to a
    half-width (deg), drawn as dashed lines at +-it on every panel (the paper's
    reported bands); `marks` a label to a time (s), drawn as a vertical line (a
    settling time; the first `len(runs)` in the runs' colours, the rest grey);
    `until` cuts the time axis (s).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for label, traj in runs.items():
        t = np.asarray(traj.t)
        q = np.degrees(np.asarray(traj.q))
        keep = slice(None) if until is None else t <= until
        for i, ax in enumerate(axes.flat):
            ax.plot(t[keep], q[keep, i], label=label, lw=1.0)
    for i, ax in enumerate(axes.flat):
        for k, (label, half) in enumerate((bands or {}).items()):
            style = dict(color=f"C{k + 3}", ls="--", lw=0.9)
            ax.axhline(half, label=label if i == 0 else None, **style)
            ax.axhline(-half, **style)
        for k, (label, at) in enumerate((marks or {}).items()):
            if at is not None:  # the first marks in the runs' colours, the rest grey
                style = dict(color=f"C{k}", ls=":") if k < len(runs) else dict(color="0.45", ls=("--", "-.")[k % 2])
                ax.axvline(at, lw=1.1, label=label if i == 0 else None, **style)
        ax.set_title(LABELS[i], fontsize=10)
        ax.set_ylabel("angle (deg)")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


ACF_LAGS = 50
"""Lags of the residual autocorrelation panels (0.5 s at 100 Hz): past the whiteness
test's 20, so that the slow decay a model error leaves is visible."""


def fit_figure(fit):
    """Measured against simulated for each record (rows) and channel (columns) of an
    identification `Fit`, with the residual below each and, below that, the residual's
    autocorrelation with the 95 % band of white noise (+-1.96 / sqrt(n)), as MATLAB's
    `resid` draws it; validation records (predicted, not fitted) follow the fitted
    ones. Returns a matplotlib Figure."""
    import matplotlib.pyplot as plt

    rows = [(e, fit.fitted[e.name], "") for e in fit.experiments]
    rows += [(e, fit.predicted[e.name], "validation ") for e in fit.validation]
    ncol = max(len(e.channels) for e, _, _ in rows)
    fig, axes = plt.subplots(
        3 * len(rows), ncol, figsize=(3.2 * ncol, 4.6 * len(rows)), squeeze=False,
        gridspec_kw={"height_ratios": [3, 1, 1.3] * len(rows)},
    )
    for row, (e, model, kind) in enumerate(rows):
        t = e.ts - e.ts[0]
        for j in range(ncol):
            ax, axr, axa = axes[3 * row, j], axes[3 * row + 1, j], axes[3 * row + 2, j]
            if j >= len(e.channels):
                for a in (ax, axr, axa):
                    a.axis("off")
                continue
            ch = e.channels[j]
            scale = 180.0 / np.pi if e.units[j] == "deg" else 1.0
            resid = e.data[:, j] - model[:, j]
            ax.plot(t, e.data[:, j] * scale, ".", ms=1.0, color="0.55", label="measured")
            ax.plot(t, model[:, j] * scale, lw=0.9, color="C2" if kind else "C3",
                    label="predicted" if kind else "model")
            axr.plot(t, resid * scale, lw=0.5, color="C0")
            n = resid.size
            lags = min(ACF_LAGS, n - 1)
            acf = autocorrelation(resid, lags)
            band = ACF_BAND_Z / np.sqrt(n)
            axa.vlines(np.arange(1, lags + 1), 0.0, acf[1:], color="C0", lw=0.8)
            axa.axhspan(-band, band, color="C1", alpha=0.25, lw=0)
            axa.axhline(0.0, color="0.3", lw=0.5)
            axa.set_xlim(0, lags + 0.5)
            _, pval = ljung_box(resid)
            axa.set_title(f"residual autocorrelation (Ljung-Box p {float(pval):.2g})", fontsize=7)
            ax.set_title(f"{kind}{e.name}: {ch}", fontsize=8)
            ax.set_ylabel(e.units[j], fontsize=8)
            axr.set_ylabel("resid.", fontsize=8)
            axa.set_ylabel("acf", fontsize=8)
            axa.set_xlabel("lag (samples)", fontsize=7)
            for a in (ax, axr, axa):
                a.grid(alpha=0.3)
                a.tick_params(labelsize=7)
            axr.set_xlabel("time (s)", fontsize=7)
        axes[3 * row, 0].legend(fontsize=7, loc="upper right", markerscale=6)
    fig.tight_layout()
    return fig


def correlation_figure(result: dict):
    """The estimates' correlation matrix (an identification or Table 2 result)."""
    import matplotlib.pyplot as plt

    names = result["correlation"]["names"]
    c = np.array([[np.nan if v is None else v for v in row] for row in result["correlation"]["matrix"]], float)
    n = len(names)
    fig, ax = plt.subplots(figsize=(max(4.8, 1.8 + 0.6 * n), max(4.0, 1.2 + 0.6 * n)))
    im = ax.imshow(c, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    for i in range(len(names)):
        for j in range(len(names)):
            txt = "n/a" if not np.isfinite(c[i, j]) else f"{c[i, j]:.2f}"
            ax.text(j, i, txt, ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
    ax.set_title("correlation of the estimates", fontsize=9)
    fig.tight_layout()
    return fig


def fit_png(fit) -> bytes:
    """PNG bytes of `fit_figure`."""
    import matplotlib

    matplotlib.use("Agg")
    return _png(fit_figure(fit))


def correlation_png(result: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    return _png(correlation_figure(result))


def sea_png(description: dict) -> bytes:
    """PNG bytes of a sea (`sea.states.describe`): the wave spectrum and the RAOs (an
    irregular sea), the roll, pitch and heave series and their periodograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, c = description["summary"], description["curves"]
    names = [f"{a} ({u})" for a, u in s["units"].items()]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    ax = axes[0, 0]
    if "wave_spectrum" in c:
        ax.plot(c["omega"], c["wave_spectrum"], "k", lw=1.2)
        ax.set_title(f"JONSWAP Hs {s['Hs_m']:g} m, Tp {s['Tp_s']:g} s, gamma {s['gamma']:g}", fontsize=10)
        ax.set_ylabel("S (m$^2$ s/rad)")
        ax = axes[0, 1]
        for k, name in enumerate(names):
            ax.plot(c["omega"], c["rao"][k], label=name.replace("(deg)", "(deg/m)").replace("(m)", "(m/m)"))
        ax.set_title(f"RAOs at heading {s['heading_deg']:g} deg", fontsize=10)
        ax.legend(fontsize=8)
    else:
        ax.set_axis_off()
        axes[0, 1].set_axis_off()
    for ax in axes[0]:
        if ax.axison:
            ax.set_xlabel("frequency (rad/s)")
            ax.grid(alpha=0.3)
    for k, name in enumerate(names):
        axes[1, 0].plot(c["t"], c["series"][k], lw=0.8, label=name)
        axes[1, 1].semilogy(c["periodogram_omega"], np.maximum(c["periodogram"][k], 1e-12), lw=0.8, label=name)
    axes[1, 0].set_xlabel("time (s)")
    axes[1, 0].set_title("ship motion", fontsize=10)
    axes[1, 1].set_xlabel("frequency (rad/s)")
    axes[1, 1].set_xlim(0, 4 * max(1.0, float(c["periodogram_omega"][np.argmax(c["periodogram"].max(0))])))
    axes[1, 1].set_title("periodograms (per rad/s)", fontsize=10)
    for ax in axes[1]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"sea {s['sea']}")
    fig.tight_layout()
    return _png(fig)


def areas_png(runs: dict, title: str = "") -> bytes:
    """PNG bytes of the paths in the crane frame's x2-y2 plane (m; the crane frame turns
    with the ship) of the ASPD (P1) and the SBP's lower tip over the last third of each
    named run, with the convex hull's area (`analysis.metrics.projected_area`, the paper's
    projected area of Figs. 5 and 7) in the legend. `runs` maps a label to a
    `Trajectory`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for k, (body, name) in enumerate((("aspd", "ASPD (P1)"), ("tip", "SBP's lower tip"))):
        ax = axes[k]
        for label, traj in runs.items():
            xy = np.asarray(getattr(traj, body))[:, :2]
            xy = xy[_window(xy.shape[0]):]
            ax.plot(xy[:, 0], xy[:, 1], lw=0.9, label=f"{label}: {hull_area(xy):.3g} m²")
        ax.set_title(f"{name}, last third", fontsize=10)
        ax.set_xlabel("x2, in-plane (m)")
        ax.set_ylabel("y2, out-of-plane (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, title="projected area", title_fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


def amplitudes_png(paper: dict, simulated: dict, title: str = "") -> bytes:
    """PNG bytes of bars of the four steady amplitudes (deg) per case, the paper's
    beside the simulator's: `paper` and `simulated` map a case ("none", "mtaps") to
    four amplitudes in the order theta1, psi1, theta2, psi2 (Table 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(paper)
    fig, axes = plt.subplots(1, len(cases), figsize=(5.5 * len(cases), 4.5))
    axes = np.atleast_1d(axes)
    x = np.arange(4)
    names = [r"$\theta_1$", r"$\psi_1$", r"$\theta_2$", r"$\psi_2$"]
    for ax, case in zip(axes, cases):
        for k, (label, data) in enumerate((("paper", paper), ("simulator", simulated))):
            bars = ax.bar(x + (k - 0.5) * 0.38, data[case], 0.38, label=label)
            ax.bar_label(bars, fmt="%.2f", fontsize=7)
        ax.set_xticks(x, names)
        ax.set_ylabel("steady amplitude (deg)")
        ax.set_title(case, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


CRITERION_MARKERS = {"lines": "s", "operators": "^", "cable_slack": "v", "sway": "o", "steepness": "*", "solve": "x",
                     "schedule": "D"}
"""The marker of each limiting criterion on an operability chart."""


def operability_png(rows, title: str = "") -> bytes:
    """PNG bytes of an operability chart (`mtaps operability`'s rows): the limiting Hs
    (m) against the peak period (s), one panel per control and one curve per heading,
    each limit with its 95 % interval and a marker for its limiting criterion
    (`CRITERION_MARKERS`; hollow where the cell is not monotone in Hs), and the
    steepness envelope dashed (cut at 1.25 times the largest limit's interval)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    controls = list(dict.fromkeys(r["control"] for r in rows))
    headings = sorted({r["heading_deg"] for r in rows})
    fig, axes = plt.subplots(1, len(controls), figsize=(4.2 * len(controls) + 0.8, 4.4), sharey=True, squeeze=False)
    top = 1.25 * max(r["hs_limit_hi_m"] if r["hs_limit_hi_m"] is not None else r["hs_limit_m"] for r in rows)
    for ax, control in zip(axes[0], controls):
        mine = [r for r in rows if r["control"] == control]
        env = sorted({(r["tp_s"], r["steepness_limit_m"]) for r in mine})
        ax.plot([e[0] for e in env], [e[1] for e in env], "k--", lw=0.8, label="steepness (DNV-RP-C205)")
        for k, h in enumerate(headings):
            pts = sorted((r for r in mine if r["heading_deg"] == h), key=lambda r: r["tp_s"])
            if not pts:
                continue
            x = np.array([r["tp_s"] for r in pts])
            y = np.array([r["hs_limit_m"] for r in pts])
            lo = np.array([r["hs_limit_lo_m"] if r["hs_limit_lo_m"] is not None else r["hs_limit_m"] for r in pts])
            hi = np.array([r["hs_limit_hi_m"] if r["hs_limit_hi_m"] is not None else r["hs_limit_m"] for r in pts])
            color = f"C{k}"
            ax.errorbar(x, y, yerr=[y - lo, hi - y], color=color, lw=1.2, capsize=3, label=f"heading {h:g} deg")
            for r in pts:
                ax.plot(r["tp_s"], r["hs_limit_m"], CRITERION_MARKERS.get(r["limiting_criterion"], "o"), color=color,
                        mfc=color if r["monotone"] else "white", ms=6)
        ax.set_title(control)
        ax.set_xlabel("peak period Tp (s)")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, top)  # the envelope runs off the top where the limits lie far below it
    axes[0, 0].set_ylabel("limiting Hs (m)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    used = sorted({r["limiting_criterion"] for r in rows})
    handles += [Line2D([], [], ls="", marker=CRITERION_MARKERS.get(c, "o"), color="grey") for c in used]
    labels += [f"limited by {c}" for c in used]
    if not all(r["monotone"] for r in rows):
        handles.append(Line2D([], [], ls="", marker="o", color="grey", mfc="white"))
        labels.append("not monotone in Hs")
    axes[0, -1].legend(handles, labels, fontsize=7, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _png(fig)
