"""Plots: time histories in the style of the paper's Fig. 4, and an identification's
measured-against-simulated records and correlation matrix."""

from __future__ import annotations

import io

import numpy as np

LABELS = (r"$\theta_1$ (ASPD, in-plane)", r"$\psi_1$ (ASPD, out-of-plane)",
          r"$\theta_2$ (SBP, in-plane)", r"$\psi_2$ (SBP, out-of-plane)")


def time_histories_png(runs: dict, title: str = "") -> bytes:
    """PNG bytes of the four swing angles (deg) against time for each named run.

    `runs` maps a label (e.g. "none", "mtaps") to a `Trajectory`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for label, traj in runs.items():
        t = np.asarray(traj.t)
        q = np.degrees(np.asarray(traj.q))
        for i, ax in enumerate(axes.flat):
            ax.plot(t, q[:, i], label=label, lw=1.0)
    for i, ax in enumerate(axes.flat):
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


def fit_figure(fit):
    """Measured against simulated for each record (rows) and channel (columns), with
    the residual below each, of an identification `Fit`. Returns a matplotlib Figure."""
    import matplotlib.pyplot as plt

    exps = fit.experiments
    ncol = max(len(e.channels) for e in exps)
    fig, axes = plt.subplots(
        2 * len(exps), ncol, figsize=(3.2 * ncol, 3.6 * len(exps)), squeeze=False,
        gridspec_kw={"height_ratios": [3, 1] * len(exps)},
    )
    for row, e in enumerate(exps):
        t = e.ts - e.ts[0]
        for j in range(ncol):
            ax, axr = axes[2 * row, j], axes[2 * row + 1, j]
            if j >= len(e.channels):
                ax.axis("off")
                axr.axis("off")
                continue
            ch = e.channels[j]
            scale = 180.0 / np.pi if e.units[j] == "deg" else 1.0
            ax.plot(t, e.data[:, j] * scale, ".", ms=1.0, color="0.55", label="measured")
            ax.plot(t, fit.fitted[e.name][:, j] * scale, lw=0.9, color="C3", label="model")
            axr.plot(t, (e.data[:, j] - fit.fitted[e.name][:, j]) * scale, lw=0.5, color="C0")
            ax.set_title(f"{e.name}: {ch}", fontsize=8)
            ax.set_ylabel(e.units[j], fontsize=8)
            axr.set_ylabel("resid.", fontsize=8)
            for a in (ax, axr):
                a.grid(alpha=0.3)
                a.tick_params(labelsize=7)
            if row == len(exps) - 1:
                axr.set_xlabel("time (s)", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right", markerscale=6)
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
