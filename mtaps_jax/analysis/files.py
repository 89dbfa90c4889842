"""Files: trajectories as CSV (header `name [unit]` per column) with a JSON metadata
sidecar, written atomically (a temporary file in the same folder, then a rename)."""

from __future__ import annotations

import functools
import io
import json
import math
import os
import shlex
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import ParameterError
from ..model.params import LINE_NAMES, param_table

SCHEMA_VERSION = 1


def atomic_write(path, data: str | bytes, *, force: bool = False) -> Path:
    """Write `data` to `path` via a temporary file and a rename, so that a reader never
    sees a half-written file. Refuses to replace an existing file unless `force`."""
    path = Path(path)
    if path.exists() and not force:
        raise ParameterError(f"{path} exists; pass --force (force=True) to overwrite it")
    if not path.parent.exists():
        raise ParameterError(f"folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise ParameterError(f"{path} is a folder; give a file name inside it")
    mode = "wb" if isinstance(data, bytes) else "w"
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise ParameterError(f"{path}: cannot write in folder {path.parent} ({err.strerror})") from None
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as an ordinary new file, not mkstemp's 0600
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError):
            raise ParameterError(f"{path}: cannot write it ({err.strerror or err})") from None
        raise
    return path


def trajectory_columns(traj) -> dict[str, np.ndarray]:
    """The trajectory's columns keyed `name [unit]` (angles in degrees)."""
    deg = np.degrees
    cols = {"time [s]": np.asarray(traj.t)}
    names = ("theta1", "psi1", "theta2", "psi2")
    for i, n in enumerate(names):
        cols[f"{n} [deg]"] = deg(np.asarray(traj.q[:, i]))
    for i, n in enumerate(names):
        cols[f"{n}_dot [deg/s]"] = deg(np.asarray(traj.qd[:, i]))
    cols["roll [deg]"] = deg(np.asarray(traj.ship[:, 0]))
    cols["pitch [deg]"] = deg(np.asarray(traj.ship[:, 1]))
    cols["heave [m]"] = np.asarray(traj.ship[:, 2])
    for i, n in enumerate(LINE_NAMES):
        cols[f"tension_cmd_{n} [N]"] = np.asarray(traj.tension_cmd[:, i])
    for i, n in enumerate(LINE_NAMES):
        cols[f"tension_{n} [N]"] = np.asarray(traj.tension[:, i])
    for i, n in enumerate(("in", "out")):
        cols[f"operator_cmd_{n} [N]"] = np.asarray(traj.operator_cmd[:, i])
        cols[f"operator_{n} [N]"] = np.asarray(traj.operator[:, i])
    cols["cable_tension [N]"] = np.asarray(traj.cable_tension)
    for body, arr in (("aspd", traj.aspd), ("tip", traj.tip)):
        for i, ax in enumerate("xyz"):
            cols[f"{body}_{ax} [m]"] = np.asarray(arr[:, i])
    return cols


def trajectory_csv(traj) -> str:
    cols = trajectory_columns(traj)
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    np.savetxt(buf, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g")
    return buf.getvalue()


def sea_description(sea) -> dict:
    """The sea state as data: per axis, lists of [amplitude, period, phase] (deg, s, deg;
    heave amplitude in m)."""
    if not hasattr(sea, "amplitude"):
        return {"kind": type(sea).__name__}
    out: dict[str, Any] = {"kind": "sinusoids"}
    amp, per, pha = (np.asarray(x) for x in (sea.amplitude, sea.period, sea.phase))
    for i, axis in enumerate(("roll", "pitch", "heave")):
        scale = 1.0 if axis == "heave" else 180.0 / math.pi
        out[axis] = [
            [float(a * scale), float(T), math.degrees(float(ph))]
            for a, T, ph in zip(amp[i], per[i], pha[i])
            if a != 0.0
        ]
    return out


@functools.cache
def software() -> dict:
    """The package's version, the git commit when it runs from a checkout (with
    `dirty` when tracked files differ from it), and the versions of JAX and diffrax."""
    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    out = {"mtaps_jax": version("mtaps-jax"), "jax": version("jax"), "diffrax": version("diffrax"), "git_commit": None}
    root = Path(__file__).resolve().parents[2]
    if (root / ".git").exists():
        try:
            head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10)
            if head.returncode == 0:
                out["git_commit"] = head.stdout.strip()
                out["git_dirty"] = bool(dirty.stdout.strip()) if dirty.returncode == 0 else None
        except (OSError, subprocess.SubprocessError):
            pass
    return out


def changed_parameters(params, reference) -> dict:
    """Every named parameter whose value differs from `reference`'s (the preset's), in
    edge units: {name: {"value", "preset", "unit"}}, and `rigid_clamp` (1 or 0) when
    the clamp differs."""
    now, ref = param_table(params), param_table(reference)
    out = {
        k: {"value": v["value"], "preset": ref[k]["value"], "unit": v["unit"]}
        for k, v in now.items()
        if v["value"] != ref[k]["value"]
    }
    if params.rigid_clamp != reference.rigid_clamp:  # the static flag, `--set rigid_clamp=0`
        out["rigid_clamp"] = {"value": int(params.rigid_clamp), "preset": int(reference.rigid_clamp), "unit": "1"}
    return out


def provenance(argv, *, params=None, reference=None, rerun=None) -> dict:
    """What a result file needs to be rerun and trusted: the command line, the software
    (`software`), the parameters that differ from the preset's (`changed_parameters`)
    and the gains, and `rerun`, the command's options as data (`mtaps simulate --from`)."""
    out = {"command_line": shlex.join(["mtaps", *argv]), "software": software()}
    if params is not None:
        out["parameters_changed"] = changed_parameters(params, reference)
        out["gains"] = {k: v["value"] for k, v in param_table(params).items() if k in ("K", "B", "Ki", "Ko")}
    if rerun is not None:
        out["rerun"] = rerun
    return out


def trajectory_metadata(params, *, preset, sea, control, y0, solver, save_rate, provenance=None) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": "mtaps-jax trajectory",
        "synthetic": True,
        "preset": preset,
        "sea": sea,
        "sea_motion": sea_description(params.sea),
        "control": control,
        "control_law": "smooth" if params.smooth else "exact",
        "clamp": "rigid" if params.rigid_clamp else "joint",
        "parameters": {k: {"value": v["value"], "unit": v["unit"]} for k, v in param_table(params).items()},
        "initial_state_deg": dict(
            zip(("theta1", "psi1", "theta2", "psi2"), map(float, np.degrees(np.asarray(y0[:4]))))
        ),
        "sampling_rate_Hz": save_rate,
        "solver": {"name": solver.solver, "rtol": float(solver.rtol), "atol": float(solver.atol),
                   "max_steps": solver.max_steps},
        "frames": {
            "theta1, psi1, theta2, psi2": "crane frame (Eq. 2 spherical angles)",
            "roll, pitch": "ship frame relative to the earth (R_x(roll) R_y(pitch))",
            "aspd_*, tip_*": "crane frame, m, origin at the boom's foot",
        },
        "line_order": list(LINE_NAMES),
        **({"provenance": provenance} if provenance is not None else {}),
    }


def write_trajectory(path, traj, metadata: dict, *, force: bool = False) -> tuple[Path, Path]:
    """Write the CSV and its sidecar `<path>.json` (both atomically)."""
    path = Path(path)
    meta_path = path.with_name(path.name + ".json")
    if meta_path.exists() and not force:
        raise ParameterError(f"{meta_path} exists; pass --force (force=True) to overwrite it")
    text = json.dumps(metadata, indent=2, allow_nan=False) + "\n"
    new = not path.exists()
    csv = atomic_write(path, trajectory_csv(traj), force=force)
    try:
        meta = atomic_write(meta_path, text, force=force)
    except BaseException:  # a record is the pair: no CSV without its sidecar
        if new:
            path.unlink(missing_ok=True)
        raise
    return csv, meta
