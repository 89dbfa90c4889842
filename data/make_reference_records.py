"""Records made by the independent reference model, for identification tests no fit
was tuned to (data/synthetic/, `ref_*`).

    python data/make_reference_records.py [--force] [--out DIR] [--duration 60]

The package's own records (data/make_synthetic.py) come from the model a fit then
uses. These come from `tests/reference.py` instead: the Lagrangian written in the
earth frame and differentiated by JAX, which shares no hand-derived inertial term
with the package. Its accelerations are integrated by SciPy's DOP853 at rtol 1e-11
(`RTOL`, `ATOL`: the integration error stays below 1e-9 rad, six orders under the
noise), sampled at 100 Hz, and 0.05 deg of white noise (seeded) is added to each
swing angle. The rig is the 1:4 prototype, uncontrolled in a calm sea, with an
elastic ASPD-SBP joint of 730 N m/rad and 0.3 N m s/rad (`TRUTH`: its relative mode
near 3.8 Hz, damping ratio ~0.5 %), or with the rigid clamp, where the reference's
Lagrangian is written in the cable's two angles alone (the beam hangs along the
cable; its two channels measure the cable's angles with their own noise). Each
record starts from the state in `RECORDS`; the sidecar gives it under
`truth_initial_state` (deg, deg/s), and no `initial_state_deg`: a fit has to
estimate it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests"))

import mtaps_jax as mj  # noqa: E402
from mtaps_jax.analysis.files import atomic_write  # noqa: E402
from mtaps_jax.sea.records import SWING  # noqa: E402

SEED = 20261224
RATE_HZ = 100.0
ANGLE_NOISE_DEG = 0.05
RTOL, ATOL = 1e-11, 1e-13
"""DOP853's tolerances (rad, rad/s): far below the 0.05 deg (8.7e-4 rad) noise."""
NOMINAL = {
    "L1": 1.2,
    "cable_damping": 0.1,
    "joint_damping": 0.5,
    "joint_stiffness": 1000.0,
    "Lx": 0.0,
    "Ly": 0.0,
    "Lz": 0.3,
    "roll_axis_z": 0.0,
    "pitch_axis_z": 0.0,
}
"""The rig's nominal values, the sidecar's `parameters` (a fit's prior knowledge)."""
TRUTH = {
    "L1": 1.23,
    "cable_damping": 0.12,
    "joint_stiffness": 730.0,
    "joint_damping": 0.3,
}
"""The rig's true values where they differ from the nominal ones."""
JOINT_ONLY = ("joint_stiffness", "joint_damping")
"""The true values a rigid-clamp record does not depend on (left out of its sidecar's
`truth`)."""
RECORDS = {
    # name: (clamp, the free angles in deg, their rates in deg/s): theta1, psi1, theta2,
    # psi2 with the joint; theta1, psi1 (the beam's follow) with the rigid clamp
    "ref_joint_bent": ("joint", (3.0, 0.0, 0.0, -2.0), (0.0, 0.0, 0.0, 0.0)),
    "ref_joint_midswing": ("joint", (5.0, 2.0, 5.5, 1.5), (-6.0, 4.0, -5.0, 6.0)),
    "ref_rigid_midswing": ("rigid", (6.0, -3.0), (4.0, 5.0)),
}
"""A release from rest with the joint bent (the joint's mode excited at ~2 to 3 deg),
a record that starts mid-swing (every rate non-zero), and a rigid-clamp record that
starts mid-swing."""


def rig(values=None, clamp="joint"):
    """The reference rig's parameters: the prototype, uncontrolled, calm, the elastic
    joint or the rigid clamp, `NOMINAL` then `values` (default `TRUTH`)."""
    p = dataclasses.replace(mj.preset("prototype", "calm", "none"), smooth=True, rigid_clamp=clamp == "rigid")
    for k, v in {**NOMINAL, **(TRUTH if values is None else values)}.items():
        p = mj.set_param(p, k, v)
    return p


def integrate(params, ts, y0):
    """(n, 2 q) states of the reference model at `ts` (s) from `y0` (rad, rad/s; q = 4
    angles with the joint, 2 under the rigid clamp), by DOP853 at `RTOL`, `ATOL`."""
    from reference import accelerations

    n = len(y0) // 2
    field = jax.jit(lambda t, y: jnp.concatenate([y[n:], accelerations(params, t, y)]))
    sol = solve_ivp(lambda t, y: np.asarray(field(t, y)), (float(ts[0]), float(ts[-1])), np.asarray(y0, float),
                    method="DOP853", t_eval=np.asarray(ts), rtol=RTOL, atol=ATOL)
    if not sol.success:
        raise RuntimeError(f"DOP853 failed: {sol.message}")
    return sol.y.T


def make(name, clamp, angles, rates, duration, rng):
    """One record: the CSV text and its sidecar."""
    ts = np.asarray(mj.save_times(duration, RATE_HZ))
    y0 = np.radians(np.array(list(angles) + list(rates), dtype=float))
    y = integrate(rig(clamp=clamp), ts, y0)
    q = y[:, : len(angles)]
    q = np.concatenate([q, q], axis=1) if clamp == "rigid" else q  # the beam on the cable
    cols = {"time [s]": ts, "roll [deg]": np.zeros_like(ts), "pitch [deg]": np.zeros_like(ts)}
    for i, a in enumerate(SWING):
        cols[f"{a} [deg]"] = np.degrees(q[:, i]) + rng.normal(0.0, ANGLE_NOISE_DEG, ts.size)
    header = ",".join(cols)
    fmt = ["%.2f"] + ["%.5f"] * (len(cols) - 1)
    body = "\n".join(",".join(f % v for f, v in zip(fmt, row)) for row in np.column_stack(list(cols.values())))
    nominal = rig(NOMINAL, clamp)
    table = {k: {"value": v["value"], "unit": v["unit"]} for k, v in mj.param_table(nominal).items()}
    truth = {k: v for k, v in TRUTH.items() if clamp == "joint" or k not in JOINT_ONLY}
    start = ", ".join(f"{a} {v:g} deg" for a, v in zip(SWING, angles))
    if any(rates):
        start += ", rates " + ", ".join(f"{v:g}" for v in rates) + " deg/s"
    meta = {
        "schema_version": 1,
        "kind": "mtaps-jax record",
        "synthetic": True,
        "description": (f"1:4 prototype with {'the elastic joint' if clamp == 'joint' else 'the rigid clamp'}, "
                        f"uncontrolled, calm, made by the reference model "
                        f"(tests/reference.py, DOP853 rtol {RTOL:g}): released from {start}"),
        "generator": "data/make_reference_records.py",
        "model": "tests/reference.py (the Lagrangian in the earth frame, differentiated by JAX)",
        "integrator": {"method": "scipy DOP853", "rtol": RTOL, "atol": ATOL},
        "seed": SEED,
        "preset": "prototype",
        "control": "none",
        "control_law": "smooth",
        "clamp": clamp,
        "parameters": table,
        "truth": {k: {"value": v, "unit": mj.PARAMETERS[k].unit} for k, v in truth.items()},
        "truth_initial_state": {**{f"{a}_0": {"value": v, "unit": "deg"} for a, v in zip(SWING, angles)},
                                **{f"{a}_dot_0": {"value": v, "unit": "deg/s"} for a, v in zip(SWING, rates)}},
        "sampling_rate_Hz": RATE_HZ,
        "frames": {
            "theta1, psi1, theta2, psi2": "crane frame (Eq. 2 spherical angles)",
            "roll, pitch": "platform relative to the earth (R_x(roll) R_y(pitch)), still",
        },
        "noise": {a: ANGLE_NOISE_DEG for a in SWING},
    }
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
    for name, (clamp, angles, rates) in RECORDS.items():
        csv, meta = make(name, clamp, angles, rates, args.duration, rng)
        path = out / f"{name}.csv"
        atomic_write(path, csv, force=args.force)
        atomic_write(path.with_name(path.name + ".json"), json.dumps(meta, indent=2) + "\n", force=args.force)
        print(f"wrote {path} ({len(csv.splitlines()) - 1} samples)")
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    mj.configure_cpu(devices=False)
    raise SystemExit(main())
