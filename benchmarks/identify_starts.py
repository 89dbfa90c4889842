"""Identification from rough starts: the joint rig's two records fitted from seeded
starts drawn in [1.3, 2.0] x the truth, with the default starts (from the data, the
multi-start, windows from the model) and without them (the start alone, the fixed
windows 2.5 to 40 s).

    python -m benchmarks.identify_starts [--starts 10] [--duration 60] [--out FILE.json]

The records (`data/synthetic/proto_joint_swing.csv`, a calm release from a 3D swing,
and `proto_joint_table2.csv`, the `stewart-table2` programme from rest; 60 s at 100 Hz,
0.05 deg noise) come from a prototype with a lightly damped ASPD-SBP joint (its
relative mode at 3.96 Hz, damping ratio 0.46 %; `JOINT_TRUTH` in
data/make_synthetic.py). Free: the cable length, the cable's and the joint's damping,
the joint's stiffness, and the swing record's four initial angles, which free their
four rates (12 parameters). A fit recovers
the truth when every estimate is within `Z_LIMIT` standard errors of it and the
reduced chi-square is below `CHI2_LIMIT`; a fit that does not is in a wrong minimum,
and should say so (a fit-quality warning). Wall times are of one process on this
machine, the first fit of each mode including its compilation; the modes alternate start by
start, so that both see alike loads.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mtaps_jax.analysis.files import atomic_write  # noqa: E402
from mtaps_jax.identification.identify import HORIZONS_S, identify

RECORDS = [ROOT / "data" / "synthetic" / f"{n}.csv" for n in ("proto_joint_swing", "proto_joint_table2")]
PHYSICAL = {"L1": 1.23, "cable_damping": 0.12, "joint_stiffness": 800.0, "joint_damping": 0.3}
"""The joint rig's true values (data/make_synthetic.py's JOINT_TRUTH)."""
INITIAL_DEG = {"theta1": 8.0, "psi1": 4.0, "theta2": 8.0, "psi2": 4.0}
"""The swing record's release."""
FREE = list(PHYSICAL) + [f"{a}_0@proto_joint_swing" for a in INITIAL_DEG]
TRUTH = {**PHYSICAL, **{f"{a}_0@proto_joint_swing": v for a, v in INITIAL_DEG.items()},
         **{f"{a}_dot_0@proto_joint_swing": 0.0 for a in INITIAL_DEG}}
"""The truth of every parameter that may be free: the initial rates too (a calm release:
all zero)."""
FACTORS = (1.3, 2.0)
"""Each physical parameter's start is the truth times a factor drawn uniformly here."""
SEED = 20261215
Z_LIMIT = 3.0
CHI2_LIMIT = 1.2
MODES = {
    "defaults": {},
    "off": {"starts": 1, "start_from_data": False, "horizons": HORIZONS_S},
}
"""`defaults`: `identify`'s own. `off`: the data's start, the multi-start and the
model's windows switched off. Both free the swing's initial rates with its angles
(the default; their truth is zero, a release from rest)."""


def draw_starts(n, seed=SEED) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{k: float(v * rng.uniform(*FACTORS)) for k, v in PHYSICAL.items()} for _ in range(n)]


def one_fit(start, mode, duration=None, **options) -> dict:
    """One fit from `start` in `mode` (`MODES`), `options` passed to `identify` over
    the mode's."""
    t0 = time.perf_counter()
    fit = identify(RECORDS, FREE, start=start, duration=duration, progress=None, **{**MODES[mode], **options})
    wall = time.perf_counter() - t0
    r = fit.result
    z = {}
    for name, e in r["estimates"].items():
        z[name] = None if e["se"] is None else (e["value"] - TRUTH[name]) / e["se"]
    chi2 = r["residual_variance"]
    recovered = all(v is not None and abs(v) <= Z_LIMIT for v in z.values()) and chi2 < CHI2_LIMIT
    return {
        "mode": mode,
        "start": start,
        "estimates": {k: e["value"] for k, e in r["estimates"].items()},
        "z": z,
        "reduced_chi2": chi2,
        "recovered": recovered,
        "warned": bool(r["quality"]["warnings"]),
        "warnings": r["quality"]["warnings"],
        "starts": {k: v for k, v in r["starts"].items() if k != "table"},
        "wall_s": round(wall, 2),
    }


def table(n, duration=None, modes=tuple(MODES), progress=sys.stderr, partial=None) -> dict:
    """The fits of `n` seeded starts in each mode, and the counts; `partial(result)`,
    if given, receives the table so far after every fit (a long run keeps what it has)."""
    starts = draw_starts(n)
    rows = []
    order = [(mode, i) for i in range(n) for mode in modes]  # the modes interleaved: alike loads
    for mode, i in order:
        row = one_fit(starts[i], mode, duration)
        row["index"] = i
        rows.append(row)
        if partial is not None:
            partial(_result(rows, modes, duration))
        if progress is not None:
            zmax = max((abs(v) for v in row["z"].values() if v is not None), default=math.nan)
            print(f"{mode:>8} start {i}: chi2 {row['reduced_chi2']:.3f}, max |z| {zmax:.3g}, "
                  f"{'recovered' if row['recovered'] else 'WRONG MINIMUM'}"
                  f"{', warned' if row['warned'] else ''} ({row['wall_s']:.1f} s)", file=progress, flush=True)
    return _result(rows, modes, duration)


def _result(rows, modes, duration) -> dict:
    summary = {}
    for mode in modes:
        rs = [r for r in rows if r["mode"] == mode]
        if not rs:
            continue
        wrong = [r for r in rs if not r["recovered"]]
        summary[mode] = {
            "fits": len(rs),
            "recovered": len(rs) - len(wrong),
            "wrong_minimum": len(wrong),
            "wrong_and_warned": sum(r["warned"] for r in wrong),
            "median_wall_s": float(np.median([r["wall_s"] for r in rs])),
        }
    return {"records": [p.name for p in RECORDS], "free": FREE, "truth": TRUTH, "factors": FACTORS,
            "duration_s": duration, "z_limit": Z_LIMIT, "chi2_limit": CHI2_LIMIT, "summary": summary, "fits": rows}


def markdown(result) -> str:
    lines = ["| mode | start | " + " | ".join(f"z {k.split('@')[0]}" for k in FREE) + " | chi2_r | outcome | wall s |",
             "|---" * (len(FREE) + 5) + "|"]
    for r in sorted(result["fits"], key=lambda r: (r["mode"], r["index"])):
        zs = " | ".join("n/a" if r["z"][k] is None else f"{r['z'][k]:+.2f}" for k in FREE)
        outcome = "recovered" if r["recovered"] else ("wrong, warned" if r["warned"] else "wrong, silent")
        lines.append(f"| {r['mode']} | {r['index']} | {zs} | {r['reduced_chi2']:.3f} | {outcome} | {r['wall_s']:.1f} |")
    for mode, s in result["summary"].items():
        lines.append(f"\n{mode}: {s['recovered']} of {s['fits']} recovered; {s['wrong_minimum']} in a wrong minimum, "
                     f"{s['wrong_and_warned']} of them warned; median wall {s['median_wall_s']:.1f} s")
    return "\n".join(lines) + "\n"


def study_writer(out, markdown):
    """`write(result)`: a study's result as `out` (JSON) and its table beside it (.md),
    each written atomically (a long study writes what it has after every fit)."""
    def write(result):
        atomic_write(out, json.dumps(result, indent=1) + "\n", force=True)
        atomic_write(Path(out).with_suffix(".md"), markdown(result), force=True)

    return write


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.identify_starts", description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=10, help="seeded starts per mode (default 10)")
    ap.add_argument("--duration", type=float, default=None, help="fit the records' first DURATION s (default all)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "identify_starts.json"))
    args = ap.parse_args(argv)
    write = study_writer(args.out, markdown)
    result = table(args.starts, args.duration, partial=write)
    write(result)
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
