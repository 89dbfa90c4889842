"""Batch evaluation: a grid of runs (gains x sea states x payload masses x controls)
simulated and reduced to metrics in one jit-compiled, vmapped call, sharded over all
available devices along the batch axis."""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _metrics
from ._params import ParameterError, Params, check_params, set_param
from ._presets import CONTROLS, sea_state, with_control
from ._simulate import SolverConfig, as_dtype, simulate

GAINS = ("K", "B", "Ki", "Ko")


def with_payload_mass(params: Params, m2: float) -> Params:
    """Set the SBP's mass, scaling the lines' pretension and threshold with it (the
    paper sets both from the SBP's mass for each lift, so the band stays 0.05 to
    0.45 m2 g for the default presets)."""
    ratio = m2 / float(params.bodies.m2)
    p = set_param(params, "m2", m2)
    p = eqx.tree_at(lambda q: q.taglines.pretension, p, p.taglines.pretension * ratio)
    return eqx.tree_at(lambda q: q.taglines.threshold, p, p.taglines.threshold * ratio)


def grid(base: Params, *, seas=("stewart-table2",), controls=("mtaps",), masses=(), **gains):
    """The cartesian product of sea states, controls, payload masses and gains.

    `gains` maps K, B, Ki or Ko to a sequence of values (edge units); an empty
    `masses` keeps the preset's. Each sea and mass gets one `none` run (the reference
    for `reduction_pct`), whether or not `controls` names it; gains do not apply to it.

    **Returns:** `(batch, rows)`: the stacked `Params` and one dict of labels per run,
    in the same order.
    """
    unknown = set(gains) - set(GAINS)
    if unknown:
        raise ParameterError(f"unknown gain(s) {sorted(unknown)}; a grid varies {', '.join(GAINS)}")
    for c in controls:
        if c not in CONTROLS:
            raise ParameterError(f"unknown control {c!r}; choose from {sorted(CONTROLS)}")
    gain_names = [g for g in GAINS if g in gains]
    combos = list(itertools.product(*[list(gains[g]) for g in gain_names]))
    runs, rows = [], []
    for sea in seas:
        p_sea = eqx.tree_at(lambda q: q.sea, base, sea_state(sea))
        for m2 in list(masses) or [float(base.bodies.m2)]:
            p_m = with_payload_mass(p_sea, m2)
            label = {"sea": sea, "m2": m2}
            runs.append(check_params(with_control(p_m, "none")))
            rows.append({**label, "control": "none", **{g: None for g in gain_names}})
            for control in (c for c in controls if c != "none"):
                for values in combos:
                    p = with_control(p_m, control)
                    for g, v in zip(gain_names, values):
                        p = set_param(p, g, v)
                    runs.append(check_params(p))
                    rows.append({**label, "control": control, **dict(zip(gain_names, values))})
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    return batch, rows


def run_metrics(params: Params, ts, y0, solver: SolverConfig):
    """Metrics of one run, computed inside the compiled function (no trajectory is
    returned): amplitudes (deg), peak tensions and operator forces (N), saturation
    (%), settling time (s, NaN if never) and solver steps."""
    traj = simulate(params, ts, y0, solver=solver)
    lo, hi = params.taglines.band
    sat_t, sat_o = _metrics.saturation_pct(traj, lo, hi, params.operators.safe_force)
    return {
        "amplitude_deg": _metrics.amplitude_deg(traj.q),
        "peak_tension_N": traj.tension.max(0),
        "peak_operator_force_N": traj.operator.max(0),
        "saturation_tension_pct": sat_t,
        "saturation_operator_pct": sat_o,
        "settling_time_s": _metrics.settling_time(traj.t, traj.q),
        "num_steps": traj.num_steps,
    }


@jax.jit
def _batched(batch, ts, y0, solver):
    return jax.vmap(lambda p: run_metrics(p, ts, y0, solver))(batch)


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh named `batch` over `devices` (default: all of them)."""
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), ("batch",))


FLOAT32_SOLVER = SolverConfig(rtol=1e-4, atol=1e-6)
"""Tolerances for float32 batches: float32 resolves about 1e-7, so rtol 1e-6 would ask
the controller for steps it cannot verify; docs/performance.md measures the metrics'
error against float64 at rtol 1e-6."""


def evaluate_batch(
    batch: Params, ts, y0=None, *, solver: SolverConfig | None = None, mesh: Mesh | None = None,
    dtype=jnp.float64,
):
    """Run every element of a stacked `Params` batch and return its metrics.

    `dtype=jnp.float32` casts the batch, times and state to float32 and, unless
    `solver` is given, uses `FLOAT32_SOLVER`: about twice the throughput, for
    screening grids where its accuracy suffices.

    The batch is padded to a multiple of the mesh's size (with copies of its first
    element, dropped from the result) and sharded along its leading axis, so the same
    call spreads over several CPU, GPU or TPU devices, or hosts under
    `jax.distributed`, without code changes.
    """
    mesh = mesh or batch_mesh()
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    size = mesh.devices.size
    pad = (-n) % size
    if pad:
        batch = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), batch)
    if solver is None:
        solver = FLOAT32_SOLVER if dtype == jnp.float32 else SolverConfig()
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    batch = jax.device_put(as_dtype(batch, dtype), sharding)
    ts = jnp.asarray(ts, dtype=dtype)
    y0 = jnp.zeros(8, dtype) if y0 is None else jnp.asarray(y0, dtype=dtype)
    out = _batched(batch, ts, y0, solver)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)


def table(rows, metrics) -> list[dict]:
    """One flat record per run: its labels, then every metric (angles in deg), and
    `reduction_pct_*` against the `none` run of the same sea and mass."""
    from ._metrics import ANGLES

    records = []
    ref = {}
    for i, row in enumerate(rows):
        if row["control"] == "none":
            ref[(row["sea"], row["m2"])] = metrics["amplitude_deg"][i]
    for i, row in enumerate(rows):
        rec = dict(row)
        amp = metrics["amplitude_deg"][i]
        for k, a in enumerate(ANGLES):
            rec[f"amplitude_{a}_deg"] = float(amp[k])
        base = ref.get((row["sea"], row["m2"]))
        if row["control"] != "none" and base is not None:
            red = 100.0 * (1.0 - amp / base)
            red = np.where(base > _metrics.MIN_REFERENCE_AMPLITUDE_DEG, red, np.nan)
            for k, a in enumerate(ANGLES):
                rec[f"reduction_{a}_pct"] = _metrics._none_if_nan(red[k])
            rec["reduction_mean_pct"] = _metrics._none_if_nan(red.mean())
        for k, line in enumerate(("F", "N", "S", "K")):
            rec[f"peak_tension_{line}_N"] = float(metrics["peak_tension_N"][i][k])
        rec["peak_operator_in_N"] = float(metrics["peak_operator_force_N"][i][0])
        rec["peak_operator_out_N"] = float(metrics["peak_operator_force_N"][i][1])
        rec["saturation_tension_pct"] = float(metrics["saturation_tension_pct"][i])
        rec["saturation_operator_pct"] = float(metrics["saturation_operator_pct"][i])
        rec["settling_time_s"] = _metrics._none_if_nan(metrics["settling_time_s"][i])
        rec["num_steps"] = int(metrics["num_steps"][i])
        records.append(rec)
    return records

