"""The initial state estimated with the fit, on records no fit was tuned to: the
reference model's three records (data/make_reference_records.py) fitted from seeded
starts 30 % off, from the truth, and with the initial state known.

    python -m benchmarks.initial_state [--fits 10] [--record NAME ...] [--duration S] [--out FILE.json]

Each record is fitted alone, on the package's defaults (the data's start, the
multi-start, the model's windows; its initial angles free, which frees their rates):

- `seeded`: `--fits` starts, each physical parameter at the truth times 1.3 or 0.7
  (the sign drawn per parameter, `SEED`); the initial values start from the data
  (the first window's estimate), as a user's would.
- `truth`: every free value, initial angles and rates included, started at the truth.
- `known`: the initial state held at the truth (the angles and rates not free), the
  physical parameters started at the truth: the standard errors a fit would have if
  the record stated its initial state.

A fit passes when every estimate (physical, initial angle and rate) lies within
`Z_LIMIT` standard errors of the truth and the reduced chi-square within its 99 %
range; the standard errors of the physical parameters are set beside the `known`
fit's (`SE_RATIO_LIMIT`, the target), and beside the ratio a damped sinusoid's
Cramer-Rao bounds give (`sinusoid_se_ratio`): the frequency and the decay rate of the
cable's pendulum mode, which carry L1 and the cable's damping, estimated with the
swing's amplitude and phase unknown against known. Wall times are of one process,
the first fit including its compilation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mtaps_jax.identification.experiments import experiment  # noqa: E402
from mtaps_jax.identification.identify import identify  # noqa: E402
from mtaps_jax.sea.records import SWING  # noqa: E402

from .identify_starts import study_writer  # noqa: E402

DATA = ROOT / "data" / "synthetic"
RECORDS = ("ref_joint_bent", "ref_joint_midswing", "ref_rigid_midswing")
SEED = 20261224
OFF = 0.3
"""Each physical parameter starts at the truth times 1 + OFF or 1 - OFF."""
Z_LIMIT = 3.0
"""Every estimate within three standard errors of the truth (a 0.3 % chance per
Gaussian estimate of a false failure)."""
SE_RATIO_LIMIT = 1.5
"""The target for a physical parameter's standard error against the `known` fit's."""
RATE_HZ = 100.0
"""The records' sampling rate (data/make_reference_records.py)."""


def truth(name: str) -> tuple[dict[str, float], dict[str, float]]:
    """The record's true physical values and initial state (free names, edge units)."""
    meta = json.loads((DATA / f"{name}.csv.json").read_text())
    physical = {k: v["value"] for k, v in meta["truth"].items()}
    initial = {f"{k}@{name}": v["value"] for k, v in meta["truth_initial_state"].items()}
    return physical, initial


def pendulum_mode(name: str) -> tuple[float, float]:
    """The cable's pendulum mode at the record's truth: its angular frequency (rad/s)
    and decay rate (1/s), from the eigenvalues of the vector field's Jacobian at rest."""
    import jax
    import jax.numpy as jnp

    import mtaps_jax as mj
    from mtaps_jax.model.dynamics import fixed

    exp = experiment(DATA / f"{name}.csv", duration=1.0)
    params = exp.params
    for k, v in truth(name)[0].items():
        params = mj.set_param(params, k, v)
    fx = fixed(params)
    lam = np.linalg.eigvals(np.asarray(jax.jacfwd(lambda y: mj.vector_field(0.0, y, (params, fx)))(jnp.zeros(8))))
    slow = min((z for z in lam if z.imag > 0), key=lambda z: z.imag)
    return float(slow.imag), float(-slow.real)


def sinusoid_se_ratio(omega: float, decay: float, duration: float, rate: float, phase: float = 0.0) -> dict:
    """The standard errors of a damped sinusoid's angular frequency and decay rate,
    A exp(-decay t) cos(omega t + phase) sampled at `rate` (Hz) for `duration` (s)
    in white noise, with the amplitude and phase estimated, against the same with
    them known: the Cramer-Rao bounds' ratio (sqrt of the inverse Fisher matrices'
    diagonals; the noise's level cancels). An undamped long record gives 2 for both
    (over [0, T] the frequency's information is the integral of t^2, T^3/3, with the
    phase known, and that of (t - T/2)^2, T^3/12, with it free)."""
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    env = np.exp(-decay * t)
    c, s = env * np.cos(omega * t + phase), env * np.sin(omega * t + phase)
    J = np.stack([-t * s, -t * c, c, -s], axis=1)  # d/d omega, d/d decay, d/d A, d/d phase at A = 1
    F = J.T @ J
    known = np.sqrt(np.diag(np.linalg.inv(F[:2, :2])))
    free = np.sqrt(np.diag(np.linalg.inv(F))[:2])
    return {"frequency": float(free[0] / known[0]), "decay": float(free[1] / known[1])}


def draw_starts(physical: dict[str, float], n: int, seed: int = SEED) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    return [{k: v * (1.0 + OFF * rng.choice((-1.0, 1.0))) for k, v in physical.items()} for _ in range(n)]


def _known_experiment(name: str, initial: dict[str, float], duration):
    """The record with its true initial state as the held y0 (rad, rad/s)."""
    exp = experiment(DATA / f"{name}.csv", duration=duration)
    y0 = np.array(exp.y0, dtype=float)
    for i, a in enumerate(SWING):
        if f"{a}_0@{name}" in initial:
            y0[i] = math.radians(initial[f"{a}_0@{name}"])
            y0[4 + i] = math.radians(initial[f"{a}_dot_0@{name}"])
    if exp.params.rigid_clamp:  # the beam follows the cable
        y0[2:4], y0[6:8] = y0[0:2], y0[4:6]
    return dataclasses.replace(exp, y0=y0)


def one_fit(name: str, mode: str, start: dict[str, float], duration=None) -> dict:
    physical, initial = truth(name)
    true = {**physical, **initial}
    if mode == "known":
        records, free = [_known_experiment(name, initial, duration)], list(physical)
    else:
        angles = [f"{a}_0@{name}" for a in SWING if f"{a}_0@{name}" in initial]
        records, free = [DATA / f"{name}.csv"], list(physical) + angles
    t0 = time.perf_counter()
    fit = identify(records, free, start=start, duration=None if mode == "known" else duration, progress=None)
    wall = time.perf_counter() - t0
    r = fit.result
    z = {k: None if e["se"] is None else (e["value"] - true[k]) / e["se"] for k, e in r["estimates"].items()}
    chi2, (lo, hi) = r["residual_variance"], r["quality"]["reduced_chi2_range99"]
    within = all(v is not None and abs(v) <= Z_LIMIT for v in z.values())
    return {
        "record": name, "mode": mode, "start": start, "free": r["free"],
        "estimates": {k: e["value"] for k, e in r["estimates"].items()},
        "se": {k: e["se"] for k, e in r["estimates"].items()},
        "z": z, "reduced_chi2": chi2, "reduced_chi2_range99": [lo, hi],
        "passed": within and lo <= chi2 <= hi,
        "warnings": r["quality"]["warnings"],
        "initial_state": r.get("initial_state"),
        "wall_s": round(wall, 2),
    }


def run(records=RECORDS, fits: int = 10, duration=None, progress=sys.stderr, partial=None) -> dict:
    rows = []
    for name in records:
        physical, initial = truth(name)
        plan = [("known", physical), ("truth", {**physical, **initial})]
        plan += [("seeded", s) for s in draw_starts(physical, fits)]
        for i, (mode, start) in enumerate(plan):
            row = one_fit(name, mode, start, duration)
            row["index"] = i - 2 if mode == "seeded" else None
            rows.append(row)
            if partial is not None:
                partial(summarise(rows, duration))
            if progress is not None:
                zmax = max((abs(v) for v in row["z"].values() if v is not None), default=math.nan)
                print(f"{name} {mode}{'' if row['index'] is None else ' ' + str(row['index'])}: chi2 "
                      f"{row['reduced_chi2']:.4f}, max |z| {zmax:.2f}, {'passed' if row['passed'] else 'FAILED'} "
                      f"({row['wall_s']:.1f} s)", file=progress, flush=True)
    return summarise(rows, duration)


def summarise(rows: list[dict], duration) -> dict:
    summary = {}
    for name in dict.fromkeys(r["record"] for r in rows):
        rs = [r for r in rows if r["record"] == name]
        known = next((r for r in rs if r["mode"] == "known"), None)
        free = [r for r in rs if r["mode"] != "known"]
        s: dict = {"fits": len(free), "passed": sum(r["passed"] for r in free)}
        if free:
            s["max_abs_z"] = {k: max(abs(r["z"][k]) for r in free if r["z"].get(k) is not None)
                              for k in free[0]["z"]}
            s["reduced_chi2"] = [min(r["reduced_chi2"] for r in free), max(r["reduced_chi2"] for r in free)]
            s["median_wall_s"] = float(np.median([r["wall_s"] for r in free]))
        omega, decay = pendulum_mode(name)
        span = duration if duration is not None else float(experiment(DATA / f"{name}.csv").ts[-1])
        s["pendulum_mode"] = {"omega_rad_s": omega, "decay_1_s": decay}
        s["sinusoid_se_ratio"] = sinusoid_se_ratio(omega, decay, span, RATE_HZ)
        if known is not None and free:
            s["known_passed"] = known["passed"]
            s["se_ratio"] = {k: max(r["se"][k] / known["se"][k] for r in free if r["se"].get(k))
                             for k in known["se"] if known["se"][k]}
        summary[name] = s
    return {"records": list(summary), "seed": SEED, "off": OFF, "z_limit": Z_LIMIT,
            "se_ratio_limit": SE_RATIO_LIMIT, "duration_s": duration, "summary": summary, "fits": rows}


def markdown(result: dict) -> str:
    lines = []
    for name, s in result["summary"].items():
        rs = [r for r in result["fits"] if r["record"] == name]
        names = rs[-1]["free"]
        lines += [f"### {name}", "",
                  "| fit | " + " | ".join(f"z {k.split('@')[0]}" for k in names) + " | chi2_r | outcome | wall s |",
                  "|---" * (len(names) + 4) + "|"]
        for r in rs:
            zs = " | ".join("held" if k not in r["z"] else "n/a" if r["z"][k] is None else f"{r['z'][k]:+.2f}"
                            for k in names)
            label = r["mode"] if r["index"] is None else f"{r['mode']} {r['index']}"
            lines.append(f"| {label} | {zs} | {r['reduced_chi2']:.4f} | {'passed' if r['passed'] else 'FAILED'} "
                         f"| {r['wall_s']:.1f} |")
        lo, hi = rs[0]["reduced_chi2_range99"]
        lines.append("")
        lines.append(f"{s['passed']} of {s['fits']} fits with the initial state free passed (every |z| <= "
                     f"{result['z_limit']:g}, the reduced chi-square in its 99 % range [{lo:.4f}, {hi:.4f}]); "
                     f"median wall {s.get('median_wall_s', math.nan):.1f} s.")
        if "se_ratio" in s:
            ratios = ", ".join(f"{k} {v:.2f}x" for k, v in s["se_ratio"].items())
            b = s["sinusoid_se_ratio"]
            lines.append(f"Largest standard error against the fit with the initial state known: {ratios} "
                         f"(target {result['se_ratio_limit']:g}x); a damped sinusoid at the cable's pendulum mode "
                         f"({s['pendulum_mode']['omega_rad_s']:.4f} rad/s, decay {s['pendulum_mode']['decay_1_s']:.2e}"
                         f"/s) gives {b['frequency']:.2f}x for its frequency and {b['decay']:.2f}x for its decay "
                         f"with its amplitude and phase free.")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.initial_state", description=__doc__.splitlines()[0])
    ap.add_argument("--fits", type=int, default=10, help="seeded starts per record (default 10)")
    ap.add_argument("--record", action="append", choices=RECORDS, help="a record to fit (default: all three)")
    ap.add_argument("--duration", type=float, default=None, help="fit the records' first DURATION s (default all)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "initial_state.json"))
    args = ap.parse_args(argv)
    write = study_writer(args.out, markdown)
    result = run(tuple(args.record or RECORDS), args.fits, args.duration, partial=write)
    write(result)
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
