"""Plots of time histories in the style of the paper's Fig. 4."""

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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
