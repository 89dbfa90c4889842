"""Batch evaluation: a grid of runs (gains x sea states x payload masses x controls)
simulated and reduced to metrics in one jit-compiled call on the batch engine
(`analysis.engine`: independent solves on the CPU, a vmapped solve on accelerators),
over all available devices along the batch axis."""

from __future__ import annotations

import functools
import itertools
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from scipy import stats

from .._errors import ParameterError
from .._xla import jit
from ..model.params import Params, check_params, set_params
from ..model.presets import CONTROLS, sea_state, with_control, with_payload_mass  # noqa: F401 (re-exported)
from ..model.simulate import SolverConfig, as_dtype, check_status, simulate
from ..sea.states import motions, parse_sea
from . import metrics as _metrics
from .engine import batch_apply, batch_mesh, check_engine, samples_in_loop
from .metrics import ANGLES

GAINS = ("K", "B", "Ki", "Ko")


def grid(base: Params, *, seas=("stewart-table2",), controls=("mtaps",), masses=(), preset: str = "prototype",
         duration: float | None = None, **gains):
    """The cartesian product of sea states, controls, payload masses and gains.

    `seas`: specs or `sea.states` seas at `preset`'s scale (`sea.states.parse_sea`), made into
    ship motions of one layout (`sea.states.motions`, tabulated over [0, `duration`] s
    when they are not all regular seas of as many components), so that one compiled
    call runs them all. A run's `sea` label is its spec.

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
    parsed = [parse_sea(s, preset) for s in seas]
    runs, rows = [], []
    for sea, motion in zip((s.label for s in parsed), motions(parsed, duration)):
        p_sea = eqx.tree_at(lambda q: q.sea, base, motion)
        for m2 in list(masses) or [float(base.bodies.m2)]:
            p_m = with_payload_mass(p_sea, m2)
            label = {"sea": sea, "m2": m2}
            runs.append(check_params(with_control(p_m, "none")))
            rows.append({**label, "control": "none", **{g: None for g in gain_names}})
            for control in (c for c in controls if c != "none"):
                for values in combos:
                    p = set_params(with_control(p_m, control), zip(gain_names, values))
                    runs.append(check_params(p))
                    rows.append({**label, "control": control, **dict(zip(gain_names, values))})
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    return batch, rows


def run_metrics(params: Params, ts, y0, solver: SolverConfig, slack_fraction=_metrics.SLACK_FRACTION,
                sample_loop: bool = False):
    """Metrics of one run, computed inside the compiled function (no trajectory is
    returned): `analysis.metrics.run_metrics` on a solve saved at `ts`, which should be the
    metrics' grid (`analysis.metrics.metric_times` at `analysis.metrics.metric_rate`) for the metrics
    to be independent of how often anyone saves. A failed run's metrics are NaN and
    its `status` says why (`check_status` raises for it on the host). `sample_loop`:
    `simulate`'s, true for independent solves (the batch engine's `"map"`)."""
    traj = simulate(params, ts, y0, solver=solver, throw=False, sample_loop=sample_loop)
    return _metrics.run_metrics(params, traj, y0, slack_fraction=slack_fraction)


@functools.partial(jit, static_argnames=("engine", "mesh"))
def _batched(batch, ts, y0, solver, slack_fraction, engine, mesh):
    """`run_metrics` of every run on the batch engine, over `y0` too when it has one
    state per run."""
    loop = samples_in_loop(engine)
    if y0.ndim == 2:
        return batch_apply(lambda a: run_metrics(a[0], ts, a[1], solver, slack_fraction, loop), (batch, y0),
                           engine=engine, mesh=mesh)
    return batch_apply(lambda p: run_metrics(p, ts, y0, solver, slack_fraction, loop), batch, engine=engine,
                       mesh=mesh)


def spread(tree, mesh: Mesh | None = None):
    """`tree`'s arrays sharded along their leading (member) axis over the mesh's
    devices (default: all of them), so that a jit-compiled, vmapped call on them runs
    each device's share of the members on that device; unchanged on one device, and
    where the leading sizes differ or do not divide evenly (members are never padded:
    a padded member would enter the means that the tuner's measures take). On the
    CPU, XLA makes one device per core only when asked
    (`--xla_force_host_platform_device_count`, which the console scripts set:
    `_xla.apply_cpu_devices`)."""
    mesh = mesh or batch_mesh()
    size = mesh.devices.size
    leaves = jax.tree_util.tree_leaves(tree)
    sizes = {jnp.shape(x)[0] if jnp.ndim(x) else None for x in leaves}
    if size == 1 or len(sizes) != 1 or None in sizes or cast(int, next(iter(sizes))) % size:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec("batch")))


def place(tree, sharding):
    """`tree`'s arrays as arrays laid out by `sharding`, from the whole batch that the
    calling process holds: each of its devices takes its slice. Under
    `jax.distributed.initialize()` every process builds the same batch and calls
    this alike, and the result spans every host's devices (`jax.device_put` in one
    process)."""
    def one(x):
        if jax.process_count() == 1:
            return jax.device_put(x, sharding)
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree_util.tree_map(one, tree)


def to_host(x) -> np.ndarray:
    """A result as a NumPy array on every process: its shards gathered from every
    host when it spans several (`multihost_utils.process_allgather`)."""
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(x)
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def chunked_map(f, xs, chunk: int):
    """`jax.vmap(f)(xs)` over the leading (member) axis, `chunk` members at a time in
    a `lax.scan` (memory: one chunk's saved trajectories), the chunks' lanes strided
    through the members (lane j of step i is member j * steps + i), so that members
    sharded in blocks over devices (`spread`) stay on their device in every step
    (`lax.map`'s contiguous chunks would put a whole step's members on one device).
    The members are padded with copies of the last to a multiple of the steps; the
    result is cut back to the members, in their order."""
    n = jax.tree_util.tree_leaves(xs)[0].shape[0]
    if n <= chunk:
        return jax.vmap(f)(xs)
    steps = -(-n // chunk)
    lanes = -(-n // steps)
    pad = steps * lanes - n
    fold = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]).reshape(  # noqa: E731
        (lanes, steps) + x.shape[1:]).swapaxes(0, 1)
    ys = jax.lax.map(jax.vmap(f), jax.tree_util.tree_map(fold, xs))
    return jax.tree_util.tree_map(lambda y: y.swapaxes(0, 1).reshape((steps * lanes,) + y.shape[2:])[:n], ys)


FLOAT32_SOLVER = SolverConfig(rtol=1e-4, atol=1e-6)
"""Tolerances for float32 batches: float32 resolves about 1e-7, so rtol 1e-6 would ask
the controller for steps it cannot verify; docs/performance.md measures the metrics'
error against float64 at rtol 1e-6."""
BATCH_SOLVER = SolverConfig(rtol=3e-6, atol=3e-8)
"""`evaluate_batch`'s and `mtaps batch-eval`'s float64 default: Tsit5 at rtol 3e-6, the
fastest setting measured accurate (within `analysis.metrics.METRIC_ACCURACY_DEG` of the
reference on the metrics' grid, with a 4x margin) on the prototype's varied batch and
a full-scale grid, with the joint and the rigid clamp, as independent solves (each run
its own steps); rtol 1e-5 is 1.04e-3 deg off on the full-scale grid with the rigid
clamp (docs/performance.md, "batch-eval's default")."""
CHUNK_BYTES = 512 * 2**20
"""Bytes of saved trajectories a chunk of a vmapped batch may hold at once: the
metrics' grid has thousands of samples a run, so 4,096 runs at once would need
gigabytes. Chunks of one size run one after another through one compiled call (a
`lax.map` over the chunks inside the call compiled in twice the time)."""
TRAJECTORY_FLOATS = 40
"""Floats a trajectory holds per sample (state, tensions, forces, positions), with
room for the metrics' temporaries: the estimate behind `CHUNK_BYTES`."""
MAP_CHUNK_RUNS = 256
"""Runs per device in a chunk of independent solves (`engine="map"`), which hold one
run's trajectory at a time per device: chunks only pace the progress reports (about
half a second of a device's work each on the prototype), at one compiled call."""


def chunk_size(n: int, n_times: int, itemsize: int, devices: int, engine: str = "vmap") -> int:
    """Runs per chunk: the batch split into as few chunks as `CHUNK_BYTES` (vmapped)
    or `MAP_CHUNK_RUNS` a device (independent solves) allows, of equal size (so that
    padding wastes little), each a multiple of the devices."""
    if engine == "map":
        fit = devices * MAP_CHUNK_RUNS
    else:
        per_run = n_times * TRAJECTORY_FLOATS * itemsize
        fit = max(devices, (max(1, CHUNK_BYTES // per_run) // devices) * devices)
    chunks = -(-n // fit)
    even = -(-n // chunks)
    return int(-(-even // devices) * devices)


TABLE_COPIES = 3
"""Copies of a batch's sea tables `evaluate_batch` may hold at once: the stacked
batch, its padded and cast copy, and the chunk placed on the devices."""


def batch_bytes(n: int, n_times: int, itemsize: int, devices: int, engine: str = "vmap", table: int = 0) -> int:
    """An estimate of `evaluate_batch`'s peak memory for `n` runs saved at `n_times`
    samples, bytes, from the sizes alone: the saved trajectories of the runs solved at
    once (a chunk's, `chunk_size`, when vmapped; one run a device as independent
    solves), `TRAJECTORY_FLOATS` of `itemsize` bytes a sample, and the runs' sea
    tables, `table` bytes each (`sea.states.table_bytes`), `TABLE_COPIES` times. What
    `mtaps batch-eval` checks against the machine's memory (`_memory.check_memory`)."""
    if n_times <= 0:
        return TABLE_COPIES * n * table
    chunk = chunk_size(n, n_times, itemsize, devices, engine)
    at_once = devices if engine == "map" else chunk
    padded = -(-n // chunk) * chunk
    return at_once * n_times * TRAJECTORY_FLOATS * itemsize + TABLE_COPIES * padded * table


def evaluate_batch(
    batch: Params, ts, y0=None, *, solver: SolverConfig | None = None, mesh: Mesh | None = None,
    dtype=jnp.float64, slack_fraction=_metrics.SLACK_FRACTION, chunk: int | None = None, progress=None,
    engine: str | None = None,
):
    """Run every element of a stacked `Params` batch and return its metrics
    (`analysis.metrics.run_metrics`; `ts` should be the metrics' grid,
    `analysis.metrics.metric_times`): the package's jit-compiled batch evaluation,
    which `mtaps batch-eval` runs.

    `batch`: `Params` whose leaves have one leading run axis (`grid`, or
    `jax.vmap`/`jnp.stack` of presets); `y0`: (8,) or (runs, 8), rad and rad/s
    (default: at rest). Returns a dict of NumPy arrays, one row per run:
    `analysis.metrics.run_metrics`'s keys and `status`.

    `engine`: `"map"` runs the runs as independent solves (a `lax.map` on each
    device), `"vmap"` as one vectorised solve; None (default) takes the backend's
    choice, `"map"` on the CPU, `"vmap"` on a GPU or TPU (`analysis.engine`). Both give
    the same metrics within the solver's tolerance.

    `solver`: default `BATCH_SOLVER` (Tsit5 at rtol 3e-6, the fastest setting measured
    accurate on the prototype's and a full-scale grid's batches). `dtype=jnp.float32`
    casts the batch, times and state to float32 and, unless `solver` is given, uses
    `FLOAT32_SOLVER`: for screening grids where its accuracy suffices.

    The batch runs in chunks of `chunk` runs (default `chunk_size`), each a call of
    one compiled function, dispatched one after another before any result is
    gathered; the last is padded (with copies of the first run, dropped from the
    result). Each chunk is split along the batch axis over `mesh`'s devices (default:
    all), so the same call spreads over several CPU, GPU or TPU devices without code
    changes. `progress(runs)`, if given, is called with the number of runs done as
    each chunk's result arrives. A failed run raises `SolveError` once every chunk is
    gathered (`check_status`).
    """
    engine = check_engine(engine)
    mesh = mesh or batch_mesh()
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    size = mesh.devices.size
    ts = jnp.asarray(ts, dtype=dtype)
    if chunk is None:
        chunk = chunk_size(n, ts.shape[0], jnp.dtype(dtype).itemsize, size, engine)
    if chunk % size:
        raise ParameterError(f"chunk = {chunk} must be a multiple of the {size} devices")
    y0 = jnp.zeros(8, dtype) if y0 is None else jnp.asarray(y0, dtype=dtype)
    if y0.shape not in ((8,), (n, 8)):
        raise ParameterError(f"y0 must have shape (8,) or (batch, 8) = ({n}, 8), got {y0.shape}")
    chunks = -(-n // chunk)
    pad = chunks * chunk - n
    if pad:
        batch = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), batch)
        if y0.ndim == 2:
            y0 = jnp.concatenate([y0, jnp.repeat(y0[:1], pad, axis=0)])
    if solver is None:
        solver = FLOAT32_SOLVER if dtype == jnp.float32 else BATCH_SOLVER
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    batch = as_dtype(batch, dtype)
    slack = jnp.asarray(slack_fraction, dtype)
    parts = []
    for k in range(chunks):
        part = jax.tree_util.tree_map(lambda x: x[k * chunk:(k + 1) * chunk], batch)
        y = place(y0[k * chunk:(k + 1) * chunk], sharding) if y0.ndim == 2 else y0
        parts.append(_batched(place(part, sharding), ts, y, solver, slack, engine, mesh))
    gathered = []
    for k, out in enumerate(parts):  # gathered once all are dispatched
        gathered.append(jax.tree_util.tree_map(to_host, out))
        if progress is not None:
            progress(min((k + 1) * chunk, n))
    parts = gathered
    out = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n], *parts)
    check_status(out["status"])
    return out


def table(rows, metrics) -> list[dict]:
    """One flat record per run: its labels, then every metric (angles in deg), and
    `reduction_pct_*` against the `none` run of the same sea and mass."""
    records = []
    ref, ref_rms = {}, {}
    for i, row in enumerate(rows):
        if row["control"] == "none":
            ref[(row["sea"], row["m2"])] = metrics["amplitude_deg"][i]
            ref_rms[(row["sea"], row["m2"])] = metrics["rms_deg"][i]
    for i, row in enumerate(rows):
        rec = dict(row)
        amp = metrics["amplitude_deg"][i]
        for k, a in enumerate(ANGLES):
            rec[f"amplitude_{a}_deg"] = float(amp[k])
        base = ref.get((row["sea"], row["m2"]))
        if row["control"] != "none" and base is not None:
            red, mean = _metrics.reduction_pct(amp, base)
            for k, a in enumerate(ANGLES):
                rec[f"reduction_{a}_pct"] = _metrics._none_if_nan(red[k])
            rec["reduction_mean_pct"] = _metrics._none_if_nan(mean)
        rms = metrics["rms_deg"][i]
        for k, a in enumerate(ANGLES):
            rec[f"rms_{a}_deg"] = float(rms[k])
            rec[f"significant_amplitude_{a}_deg"] = float(2.0 * rms[k])
            rec[f"most_probable_max_{a}_deg"] = float(metrics["most_probable_max_deg"][i][k])
        base_rms = ref_rms.get((row["sea"], row["m2"]))
        if row["control"] != "none" and base_rms is not None:
            red, mean = _metrics.reduction_pct(rms, base_rms)
            for k, a in enumerate(ANGLES):
                rec[f"reduction_significant_{a}_pct"] = _metrics._none_if_nan(red[k])
            rec["reduction_significant_mean_pct"] = _metrics._none_if_nan(mean)
        for k, line in enumerate(("F", "N", "S", "K")):
            rec[f"peak_tension_{line}_N"] = float(metrics["peak_tension_N"][i][k])
        rec["peak_operator_in_N"] = float(metrics["peak_operator_force_N"][i][0])
        rec["peak_operator_out_N"] = float(metrics["peak_operator_force_N"][i][1])
        rec["saturation_tension_pct"] = float(metrics["saturation_tension_pct"][i])
        rec["saturation_operator_pct"] = float(metrics["saturation_operator_pct"][i])
        rec["settling_time_s"] = _metrics._none_if_nan(metrics["settling_time_s"][i])
        rec["num_steps"] = int(metrics["num_steps"][i])
        rec.update(_validity_columns({k: metrics[k][i] for k in VALIDITY_KEYS}))
        records.append(rec)
    return records



VALIDITY_KEYS = ("static_cable_tension_N", "min_cable_tension_N", "min_cable_tension_ratio", "slack", "slack_pct",
                 "max_abs_psi_deg", "min_line_cosine", "valid")


def _validity_columns(v) -> dict:
    """A run's validity (`analysis.metrics.validity`) as flat columns, with `invalid` naming
    the limits it crosses ('' when valid)."""
    past = _metrics.lines_past_outlet(v)
    psi = float(np.max(v["max_abs_psi_deg"]))
    why = (["slack cable"] if bool(v["slack"]) else []) + (
        [f"|psi| > {_metrics.MAX_PSI_DEG:g} deg"] if psi > _metrics.MAX_PSI_DEG else []) + (
        ["line past its outlet"] if past else [])
    return {
        "min_cable_tension_N": float(v["min_cable_tension_N"]),
        "min_cable_tension_ratio": float(v["min_cable_tension_ratio"]),
        "slack": bool(v["slack"]),
        "slack_time_pct": float(v["slack_pct"]),
        "max_abs_psi_deg": psi,
        "lines_past_outlet": ",".join(past),
        "valid": bool(v["valid"]),
        "invalid": ";".join(why),
    }


ENSEMBLE_PREFIXES = ("rms_", "significant_amplitude_", "most_probable_max_", "reduction_significant_", "amplitude_",
                     "reduction_")
"""The columns an ensemble averages (`ensembles`): the irregular-sea figures and the
max - min amplitudes and their reductions."""
ENSEMBLE_SCATTER_PCT = 5.0
"""An ensemble's significant amplitudes should be known to this share (their
standard error over the seeds, %): `batch-eval` warns above it."""


def ensembles(records, of: dict, confidence: float = 0.95) -> list[dict]:
    """The seed ensembles of a batch's records (`table`): the runs whose sea `of` maps
    to one label (an irregular sea's realisations, `sea.states.ensemble`), grouped with
    their mass, control and gains. Per group: `sea` (the ensemble's label), `seeds`
    (how many), every `ENSEMBLE_PREFIXES` column's mean under its own name and the
    half-width of its `confidence` interval (Student's t over the seeds) as
    `<column>_ci95` (for 0.95), and `scatter_pct`, the largest standard error of a
    significant amplitude as a share of its mean (%). Groups of one run are left out."""
    groups = {}
    for r in records:
        if r["sea"] not in of:
            continue
        key = (of[r["sea"]], r["m2"], r["control"], *((g, r.get(g)) for g in GAINS if g in r))
        groups.setdefault(key, []).append(r)
    tag = f"_ci{round(100 * confidence)}"
    out = []
    for key, runs in groups.items():
        n = len(runs)
        if n < 2:
            continue
        t = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1))
        rec = {"sea": key[0], "m2": key[1], "control": key[2], **dict(key[3:]), "seeds": n}
        scatter = []
        columns = [c for c in runs[0] if c.startswith(ENSEMBLE_PREFIXES)]
        for c in columns:
            v = np.array([np.nan if r.get(c) is None else float(r[c]) for r in runs])
            if not np.all(np.isfinite(v)):
                rec[c], rec[c + tag] = None, None
                continue
            se = float(v.std(ddof=1) / np.sqrt(n))
            rec[c], rec[c + tag] = float(v.mean()), t * se
            if c.startswith("significant_amplitude_") and v.mean() > 0:
                scatter.append(100.0 * se / float(v.mean()))
        rec["scatter_pct"] = max(scatter) if scatter else None
        out.append(rec)
    return out
