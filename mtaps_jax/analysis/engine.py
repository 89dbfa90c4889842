"""The batch engine: one function applied to every member of a batch, as independent
solves (`"map"`: a `lax.map` on each device, inside a `shard_map` over the devices)
or as one vectorised solve (`"vmap"`), chosen per backend (`default_engine`).

Why two. An adaptive solve under `vmap` runs every lane to the slowest lane's number
of steps, with every lane's work at every step, and XLA compiles the batched loop
body as one wide function. On the CPU, where XLA compiles one solve's loop into one
tight function (the console scripts' loop settings, `_xla.configure_cpu`),
independent solves are faster where the lanes differ: 8.1x (rigid) and 5.0x (joint)
on the benchmarks' varied prototype batch over two devices (docs/performance.md,
"The batch engine"). On a GPU, lanes are what the hardware runs in parallel and
`vmap` is the way to fill it. `evaluate_batch` (and batch-eval), the paper's runs
and the tuner (`search.engine`, None) take the backend's default from here; each
can be told otherwise."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from .._errors import ParameterError

ENGINES: tuple[str, ...] = ("map", "vmap")
VMAP_BACKENDS = ("gpu", "cuda", "rocm", "tpu")
"""Backends on which `vmap` is the default: accelerators, whose throughput comes from
many lanes in lockstep."""


def default_engine(backend: str | None = None) -> str:
    """`"vmap"` on an accelerator (`VMAP_BACKENDS`), else `"map"`; `backend` defaults
    to JAX's default backend."""
    return "vmap" if (backend or jax.default_backend()) in VMAP_BACKENDS else "map"


def check_engine(engine: str | None) -> str:
    """`engine`, or the backend's default for None; anything else is an error naming
    the choices."""
    if engine is None:
        return default_engine()
    if engine not in ENGINES:
        raise ParameterError(f"engine = {engine!r}; choose from {', '.join(ENGINES)} (or None: the backend's "
                             f"default, {default_engine()!r} here)")
    return engine


def samples_in_loop(engine: str | None) -> bool:
    """Whether a solve on `engine` (None: the backend's default) evaluates its saved
    samples in a loop (`simulate(..., sample_loop=True)`): under independent solves,
    where the loop compiles into one tight body; a vmapped batch keeps the vectorised
    form, which an accelerator runs well (docs/performance.md, "The metrics at the
    solve's speed")."""
    return check_engine(engine) == "map"


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh named `batch` over `devices` (default: all of them)."""
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), ("batch",))


def _members(xs) -> int:
    sizes = {jnp.shape(x)[0] for x in jax.tree_util.tree_leaves(xs)}
    if len(sizes) != 1:
        raise ParameterError(f"a batch's arrays must share their leading (member) axis, got sizes {sorted(sizes)}")
    return int(next(iter(sizes)))


def batch_apply(f, xs, *, engine: str | None = None, mesh: Mesh | None = None):
    """`f` applied to each member of `xs` (a pytree of arrays with one leading member
    axis), the results stacked along that axis: `jax.vmap(f)(xs)` in value.

    `engine="map"` runs the members as independent solves: the batch is split in
    equal blocks over `mesh`'s devices (default: all; padded with copies of the last
    member, dropped from the result, when the devices do not divide it), and each
    device runs its block one member after another (`lax.map`). `engine="vmap"` is
    `jax.vmap(f)`, sharded as its input is. None takes the backend's default
    (`default_engine`). Traceable: call it inside `jit`, `grad` or `jacfwd`."""
    engine = check_engine(engine)
    n = _members(xs)
    if engine == "vmap":
        return jax.vmap(f)(xs)
    mesh = mesh or batch_mesh()
    size = mesh.devices.size
    if size == 1:
        return jax.lax.map(f, xs)
    pad = -n % size
    if pad:
        xs = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), xs)
    spec = PartitionSpec("batch")
    # check_vma=False: the solves' while loops carry values that the varying-manual-axes
    # check cannot type (every member is independent, nothing crosses devices)
    run = jax.shard_map(lambda block: jax.lax.map(f, block), mesh=mesh, in_specs=spec, out_specs=spec,
                        check_vma=False)
    ys = run(xs)
    return jax.tree_util.tree_map(lambda y: y[:n], ys) if pad else ys
