"""Regenerate the synthetic prototype records in data/synthetic/ (exactly: seeded).

    python data/make_synthetic.py [--force] [--duration 60]

Each record is the model's response of the 1:4 prototype with the true parameters in
`TRUTH` (which differ from the preset's nominal values, the starting point of a fit),
sampled at 100 Hz, with white noise of 0.05 deg on each swing angle and 0.5 N on each
tagline tension. The platform's angles are written without noise (a platform
controller's reported attitude; a spline through noisy angles would differentiate the
noise into the excitation, docs/data.md). The `_bias` variants add a constant bias to
each swing angle (`BIAS_DEG`). Metadata: `synthetic: true`, the nominal parameters,
the truth, the noise and the bias.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import mtaps_jax as mj  # noqa: E402
from mtaps_jax.analysis.files import atomic_write  # noqa: E402
from mtaps_jax.sea.records import SWING  # noqa: E402

SEED = 20261213
RATE_HZ = 100.0
ANGLE_NOISE_DEG = 0.05
TENSION_NOISE_N = 0.5
NOMINAL = {
    "L1": 1.2,
    "cable_damping": 0.1,
    "joint_damping": 5.0,
    "joint_stiffness": 1000.0,
    "K": 2000.0,
    "B": 150.0,
    "Lx": 0.0,
    "Ly": 0.0,
    "Lz": 0.3,
    "roll_axis_z": 0.0,
    "pitch_axis_z": 0.0,
}
"""The rig's nominal values, the records' metadata (set explicitly, so that the
records do not change when the preset's defaults do)."""
TRUTH = {
    "L1": 1.23,
    "cable_damping": 0.12,
    "joint_stiffness": 800.0,
    "K": 1800.0,
    "B": 165.0,
}
"""The rig's true values where they differ from the nominal ones; every other
parameter is at its nominal value."""
BIAS_DEG = {"theta1": 0.3, "psi1": -0.2, "theta2": 0.25, "psi2": 0.15}
GENERATOR = mj.SolverConfig(rtol=1e-10, atol=1e-12)
"""Tolerances far below the noise, so the records carry the model's exact response."""

RECORDS = {
    # name: (control, sea, initial angles in deg, channels beyond the swing angles)
    "proto_none_table2": ("none", "stewart-table2", None, ()),
    "proto_none_fig11": ("none", "stewart-fig11", None, ()),
    "proto_mtaps_table2": ("mtaps", "stewart-table2", None, ("tension",)),
    "proto_mtaps_fig11": ("mtaps", "stewart-fig11", None, ("tension",)),
    "proto_swing": ("none", "calm", dict(theta1=8.0, psi1=4.0, theta2=3.0, psi2=6.0), ()),
}
BIASED = ("proto_none_table2", "proto_mtaps_table2", "proto_swing")
JOINT_TRUTH = {
    "L1": 1.23,
    "cable_damping": 0.12,
    "joint_stiffness": 800.0,
    "joint_damping": 0.3,
}
"""A rig with a lightly damped ASPD-SBP joint: its relative mode at 3.96 Hz with a
damping ratio of 0.46 % (the model linearised at rest), the cable's pendulum at 0.376
Hz with 0.06 %: the identification's hard case (docs/identification.md, "Starts")."""
JOINT_RECORDS = {
    "proto_joint_swing": ("none", "calm", dict(theta1=8.0, psi1=4.0, theta2=8.0, psi2=4.0), ()),
    "proto_joint_table2": ("none", "stewart-table2", None, ()),
}
JOINT_SEED = SEED + 1
"""The joint rig's records draw their noise from a seed of their own, so that the
records above stay as they were."""


def make(name, control, sea, initial, extra, duration, rng, bias=None, true_values=None):
    true_values = TRUTH if true_values is None else true_values
    # the records' elastic joint ("clamp": "joint"), whatever the preset's default clamp
    nominal = dataclasses.replace(mj.preset("prototype", sea, control), smooth=True, rigid_clamp=False)
    for k, v in NOMINAL.items():
        nominal = mj.set_param(nominal, k, v)
    truth = nominal
    for k, v in true_values.items():
        truth = mj.set_param(truth, k, v)
    ts = mj.save_times(duration, RATE_HZ)
    y0 = mj.initial_sway_deg(**(initial or {}))
    traj = mj.simulate(truth, ts, y0, solver=GENERATOR)
    t = np.asarray(traj.t)
    n = t.size
    cols = {"time [s]": t}
    cols["roll [deg]"] = np.degrees(np.asarray(traj.ship[:, 0]))
    cols["pitch [deg]"] = np.degrees(np.asarray(traj.ship[:, 1]))
    for i, a in enumerate(SWING):
        clean = np.degrees(np.asarray(traj.q[:, i]))
        cols[f"{a} [deg]"] = clean + rng.normal(0.0, ANGLE_NOISE_DEG, n) + (bias or {}).get(a, 0.0)
    noise = {a: ANGLE_NOISE_DEG for a in SWING}
    if "tension" in extra:
        for i, ln in enumerate(mj.LINE_NAMES):
            cols[f"tension_{ln} [N]"] = np.asarray(traj.tension[:, i]) + rng.normal(0.0, TENSION_NOISE_N, n)
            noise[f"tension_{ln}"] = TENSION_NOISE_N
    header = ",".join(cols)
    fmt = ["%.2f"] + ["%.5f"] * (len(cols) - 1)
    body = "\n".join(",".join(f % v for f, v in zip(fmt, row)) for row in np.column_stack(list(cols.values())))
    table = {k: {"value": v["value"], "unit": v["unit"]} for k, v in mj.param_table(nominal).items()}
    meta = {
        "schema_version": 1,
        "kind": "mtaps-jax record",
        "synthetic": True,
        "description": (
            f"synthetic 1:4 prototype record: control {control}, platform programme {sea}, "
            + ("released from " + ", ".join(f"{k} {v:g} deg" for k, v in initial.items()) if initial else "starting at rest")
            + (", constant angle bias" if bias else "")
        ),
        "generator": "data/make_synthetic.py",
        "seed": SEED,
        "preset": "prototype",
        "control": control,
        "control_law": "smooth",
        "clamp": "joint",
        "parameters": table,
        "truth": {k: {"value": v, "unit": mj.PARAMETERS[k].unit} for k, v in true_values.items()},
        "bias_deg": bias or {},
        "sampling_rate_Hz": RATE_HZ,
        "frames": {
            "theta1, psi1, theta2, psi2": "crane frame (Eq. 2 spherical angles)",
            "roll, pitch": "platform relative to the earth (R_x(roll) R_y(pitch))",
        },
        "noise": noise,
        "line_order": list(mj.LINE_NAMES),
    }
    if not initial:
        meta["initial_state_deg"] = {a: 0.0 for a in SWING}
        meta["initial_state_note"] = "the rig starts at rest"
    return header + "\n" + body + "\n", meta


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "synthetic"))
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    jobs = [(name, spec, None) for name, spec in RECORDS.items()]
    jobs += [(f"{name}_bias", RECORDS[name], BIAS_DEG) for name in BIASED]
    jobs = [(*job, rng, None) for job in jobs]
    joint_rng = np.random.default_rng(JOINT_SEED)
    jobs += [(name, spec, None, joint_rng, JOINT_TRUTH) for name, spec in JOINT_RECORDS.items()]
    for name, (control, sea, initial, extra), bias, gen, true_values in jobs:
        csv, meta = make(name, control, sea, initial, extra, args.duration, gen, bias, true_values)
        if true_values is JOINT_TRUTH:
            meta["seed"] = JOINT_SEED
        path = out / f"{name}.csv"
        atomic_write(path, csv, force=args.force)
        atomic_write(path.with_name(path.name + ".json"), json.dumps(meta, indent=2) + "\n", force=args.force)
        print(f"wrote {path} ({len(csv.splitlines()) - 1} samples)")
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    mj.configure_cpu(devices=False)
    raise SystemExit(main())
