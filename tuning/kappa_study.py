"""The coupling study: how the tuned full-scale ss3 MTAPS row changes with the
ASPD-SBP joint's stiffness, kappa = joint_stiffness / (m2 g L2), from 10 to the rigid
clamp (docs/tuning.md, "Coupling").

    python tuning/kappa_study.py [--kappa 10,30,100] [--out tuning/kappa-study]

Each kappa is one `tune` of the row (`mtaps_jax.tuning.tune_rows`) with the preset's
other values, the elastic joint (`rigid_clamp = 0`) at that stiffness, and the study's
settings below: a smaller robust batch and screen than the gain tables' (4 phases x 2
draws, 32 screened sets, 1 start of at most 15 iterations, 32 verification members),
stated in the output, so that the whole study runs in minutes. The rigid clamp's row is tuned with
the same settings. Writes PREFIX.csv, PREFIX.md, PREFIX.json and PREFIX.png
atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax

import mtaps_jax
from mtaps_jax import tuning
from mtaps_jax.analysis import metrics as _metrics
from mtaps_jax.analysis.files import atomic_write
from mtaps_jax.model.presets import preset
from mtaps_jax.tuning import files as gf
from mtaps_jax.tuning import table as gt

STUDY = tuning.Problem(
    preset="full-scale", phases=4, draws=2, verify_members=32,
    search=tuning.Search(screen=32, screen_members=4, starts=1, iterations=15),
)
"""The study's settings (the gain tables' are `mtaps_jax/resources/tuning/full-scale.toml`'s)."""
G = 9.81


def kappa_overrides(kappa: float | None, base_problem: tuning.Problem = STUDY) -> tuple:
    """The `--set` pairs of a kappa (None: the rigid clamp): the elastic joint at
    joint_stiffness = kappa m2 g L2 (N m/rad) of the preset's payload."""
    if kappa is None:
        return (("rigid_clamp", 1.0),)
    b = preset(base_problem.preset).bodies
    return (("rigid_clamp", 0.0), ("joint_stiffness", kappa * float(b.m2) * G * float(b.L2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kappa", default="10,30,100", help="comma-separated kappas (the rigid clamp is added)")
    ap.add_argument("--out", default="tuning/kappa-study", help="output prefix")
    args = ap.parse_args(argv)
    kappas = [float(k) for k in args.kappa.split(",")] + [None]
    rows = []
    for kappa in kappas:
        problem = dataclasses.replace(STUDY, overrides=kappa_overrides(kappa))
        t0 = time.perf_counter()
        (r,) = gt.tune_rows(problem, ["ss3"], ["mtaps"],
                            report=lambda text, k=kappa: print(f"kappa {k or 'rigid'}: {text}", file=sys.stderr))
        rows.append({"kappa": kappa, "joint_stiffness": dict(problem.overrides).get("joint_stiffness"),
                     "wall_s": time.perf_counter() - t0, **{k: r[k] for k in KEYS}})
    doc = {"settings": dataclasses.asdict(STUDY), "sea": "ss3", "control": "mtaps", "rows": rows}
    atomic_write(f"{args.out}.json", json.dumps(doc, indent=1) + "\n", force=True)
    atomic_write(f"{args.out}.csv", table_csv(rows), force=True)
    atomic_write(f"{args.out}.md", table_md(rows), force=True)
    atomic_write(f"{args.out}.png", figure(rows), force=True)
    print(table_md(rows))
    return 0


KEYS = ("K", "B", *[f"reduction_{n}_pct" for n in _metrics.ANGLES], "reduction_mean_pct",
        "worst_reduction_mean_pct", "transient_settling_s", "worst_transient_settling_s", "worst_headroom_N",
        "ideal_reduction_mean_pct", "violated", "targets_missed")


def _label(kappa):
    return "rigid" if kappa is None else f"{kappa:g}"


def table_csv(rows) -> str:
    cols = ("kappa", "joint_stiffness", *KEYS, "wall_s")
    lines = [",".join(cols)]
    for r in rows:
        lines.append(",".join("" if r.get(c) is None else (_label(r[c]) if c == "kappa" else str(r[c])) for c in cols))
    return "\n".join(lines) + "\n"


def table_md(rows) -> str:
    f = gf._f
    out = ["| kappa | joint N m/rad | K N/rad | B N s/rad | reduction % (theta1, psi1, theta2, psi2) | mean nominal / "
           "worst | settling s nominal / worst | headroom N worst | ideal winch mean % | status | wall s |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        red = ", ".join(f(r[f"reduction_{n}_pct"]) for n in _metrics.ANGLES)
        js = "-" if r["joint_stiffness"] is None else f"{r['joint_stiffness']:.3g}"
        status = "; ".join(x for x in (r["violated"] and "VIOLATED: " + r["violated"],
                                       r["targets_missed"] and "misses: " + r["targets_missed"]) if x) or "ok"
        out.append(f"| {_label(r['kappa'])} | {js} | {r['K']:.4g} | {r['B']:.4g} | {red} | "
                   f"{f(r['reduction_mean_pct'])} / {f(r['worst_reduction_mean_pct'])} | "
                   f"{f(r['transient_settling_s'], 2)} / {f(r['worst_transient_settling_s'], 2)} | "
                   f"{f(r['worst_headroom_N'], 0)} | {f(r['ideal_reduction_mean_pct'])} | {status} | {r['wall_s']:.0f} |")
    return "\n".join(out) + "\n"


def figure(rows) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtaps_jax.viz.plots import _png

    x = list(range(len(rows)))
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    for n in _metrics.ANGLES:
        a.plot(x, [r[f"reduction_{n}_pct"] for r in rows], "o-", label=n)
    a.plot(x, [r["worst_reduction_mean_pct"] for r in rows], "k--", label="worst member, mean")
    a.set(ylabel="reduction, % (nominal)", xlabel="kappa = k_joint / (m2 g L2)")
    b.plot(x, [r["transient_settling_s"] or float("nan") for r in rows], "o-", label="nominal")
    b.plot(x, [r["worst_transient_settling_s"] or float("nan") for r in rows], "s--", label="worst member")
    b.set(ylabel="transient settling, s", xlabel="kappa = k_joint / (m2 g L2)")
    for ax in (a, b):
        ax.set_xticks(x, [_label(r["kappa"]) for r in rows])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("full scale, ss3, MTAPS: tuned at each coupling (0.2 s winch)", fontsize=9)
    fig.tight_layout()
    return _png(fig)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    mtaps_jax.configure_cpu(devices=False)
    sys.exit(main())
