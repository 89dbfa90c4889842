"""XLA settings for the simulator's programs on the CPU.

The vector field is a few hundred scalar operations, so on the CPU its cost is the
number and kind of kernels XLA emits and how its runtime dispatches them, not
arithmetic. Two settings, each measured on this project's 2-core machine (jaxlib
0.10.2; docs/performance.md, "XLA's CPU runtime: one function per solve" and "XLA's
CPU emitters"):

- `--xla_cpu_use_fusion_emitters=false`: XLA's newer CPU fusion emitters (on by
  default since jaxlib 0.5) compile the field's forward-mode derivative to kernels
  that cost several times those of the older elemental emitter: the forward-mode
  Jacobian of a 60 s prototype run takes 7x less time without them, a full-scale
  batch 9x less, a reverse-mode gradient 1.3x less and the rigid clamp's rollout
  1.9x less.
- `xla_cpu_small_while_loop_byte_threshold` (a backend option, `BACKEND_OPTIONS`):
  XLA's CPU runtime executes a loop body as a sequence of thunks (one per fused
  kernel), and where any buffer a body touches exceeds 512 bytes it dispatches them
  through a dependency graph built per iteration, which costs microseconds per
  solver step, several times the arithmetic of a step. A while loop whose bytes
  accessed are below this threshold, and which holds no custom call, scatter, sort
  or library dot, is instead compiled into one function (XLA's
  `SmallWhileLoopHoistingPass`; the default threshold, 1,024 bytes, takes no solve
  of this project's). Raised above any loop here, every single (unvmapped) solve and
  every batch reduced to metrics in the loop compiles so: a 60 s prototype rollout
  with the elastic joint runs 6.9x faster, the reverse gradient 4.5x, the
  forward-mode Jacobian 3.8x (side by side), an identification fit 5x once compiled
  (against the full benchmark of the day before), and a tabulated (irregular or
  recorded) sea no longer costs more than a regular one; the rollout's compile time
  is unchanged, the forward-mode Jacobian's first call 1.24x longer. The one
  function runs on one thread: a batch of thousands of runs vmapped on one XLA
  device no longer spreads its large kernels over the cores (on 2 cores, N = 4,096
  ran at 0.6x to 0.8x with the explicit solvers, the Rosenbrock solvers' as fast, and
  the tuner's batch of 64 at 0.6x), while batches spread over one device per core,
  as the console scripts run them (`configure_cpu`), ran as fast or faster (a tune's
  refinement step 1.03x, its verification 1.46x, `batch-eval` 1.17x). A library user
  running large batches on one device gives XLA a device per core (below) or opts out.

The results agree to round-off (the exact law's kinks aside, where two compilations
may take different valid step sequences). A single solve and the same solve in a
vmapped `simulate` (whose loop keeps the thunk runtime) differ by that round-off,
which can flip a step's acceptance: their step sequences may differ within the
tolerance. The settings only affect XLA's CPU backend.

Importing `mtaps_jax` sets none of them. Where they go:

- The emitter setting can be given per program: the package's own compiled programs
  carry it (`jit`, with `COMPILER_OPTIONS`), and a user's own `jax.jit` around a
  package function takes it with `jax.jit(f, compiler_options=mtaps_jax.COMPILER_OPTIONS)`
  (a function jitted inside another is compiled with the outer one's options).
- The loop threshold (a backend option) and one CPU device per core
  (`--xla_force_host_platform_device_count`) can only be set in `XLA_FLAGS` before
  JAX starts its backend. The console scripts (`mtaps`, `tune`) set both, and the
  emitter flag, first thing in `main`; a library user asks for the same with one call,
  `mtaps_jax.configure_cpu()`, before the first computation. Without it, a single
  60 s prototype rollout runs 3x (elastic joint) to 11x (rigid clamp) slower
  (docs/performance.md, "XLA's CPU runtime: one function per solve").

`configure_cpu` adds each setting to `os.environ["XLA_FLAGS"]` (the backend option
into an `--xla_backend_extra_options` already given, beside the options it sets), so
child processes inherit them, unless

- `XLA_FLAGS` already sets it (yours wins),
- the environment sets `MTAPS_XLA_DEFAULTS=0`,
- the installed jaxlib is outside `TESTED_JAXLIB` for the emitter flag and the loop
  option (an XLA that does not know a flag aborts the process, so these are only given
  to versions they were measured on; the device count is old and stable), or
- JAX's backends are already initialised (a computation ran first): XLA reads its
  flags once, so nothing is changed, and `configure_cpu` warns.

XLA runs a small vectorised program such as a batch of simulations on about one core;
spread over one device per core (`analysis.batch.spread`, `evaluate_batch`), a tune's
and a batch evaluation's members run on every core: a refinement step of the
full-scale tune measured 1.9x faster on two (docs/performance.md, "Batches across the
CPU's cores").
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar, cast, overload

import jax
import jaxlib.version
from jax._src import core as jax_core  # trace_state_clean: whether any trace is active
from jax._src import xla_bridge  # JAX's own record of whether XLA has started

_P = ParamSpec("_P")
_R = TypeVar("_R")

CPU_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)
"""Added to XLA_FLAGS (see the module's docstring)."""
BACKEND_OPTIONS = (("xla_cpu_small_while_loop_byte_threshold", "1000000000"),)
"""Added to XLA_FLAGS' `--xla_backend_extra_options` (see the module's docstring):
1e9 bytes, above the bytes accessed of any loop of this project's programs."""
EXTRA_OPTIONS_FLAG = "--xla_backend_extra_options"
"""The flag that carries XLA's backend options, comma-separated `key=value` pairs."""
OPT_OUT = "MTAPS_XLA_DEFAULTS"
"""Set to 0 to leave XLA_FLAGS as it is."""
TESTED_JAXLIB = ((0, 10), (0, 11))
"""jaxlib versions [from, to) that know `CPU_FLAGS` and `BACKEND_OPTIONS` and were
measured with them."""


def _version(text: str) -> tuple[int, int]:
    major, minor = (int("".join(c for c in part if c.isdigit()) or 0) for part in text.split(".")[:2])
    return major, minor


def _tested() -> bool:
    """Whether the installed jaxlib is one the settings were measured on."""
    lo, hi = TESTED_JAXLIB
    return lo <= _version(jaxlib.version.__version__) < hi


COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False} if _tested() else {}
"""The per-program form of `CPU_FLAGS` (the older fusion emitter), for
`jax.jit(..., compiler_options=COMPILER_OPTIONS)`: the package's own programs carry
it (`jit`); empty for a jaxlib outside `TESTED_JAXLIB`."""


@overload
def jit(fun: None = None, **kwargs: Any) -> Callable[[Callable[_P, _R]], Callable[_P, _R]]: ...
@overload
def jit(fun: Callable[_P, _R], **kwargs: Any) -> Callable[_P, _R]: ...
def jit(fun: Callable | None = None, **kwargs: Any) -> Any:
    """`jax.jit` with `COMPILER_OPTIONS`: how the package compiles the programs it runs
    itself. JAX takes compiler options on the outermost jit only (a nested one with
    them is an error), so called under another transformation (a user's `jax.jit`,
    `vmap`), the function is jitted without them and the outer program's options
    apply. Usable as a decorator, also with keyword arguments."""
    if fun is None:
        return lambda f: jit(f, **kwargs)
    options = {**COMPILER_OPTIONS, **kwargs.pop("compiler_options", {})}
    top, nested = jax.jit(fun, compiler_options=options, **kwargs), jax.jit(fun, **kwargs)

    @functools.wraps(fun)
    def call(*args, **kw):
        return (top if jax_core.trace_state_clean() else nested)(*args, **kw)

    cast(Any, call).lower = top.lower  # jax.jit's ahead-of-time lowering, for inspection
    return call


def _settable(environ) -> bool:
    """Whether XLA_FLAGS may still be changed: not opted out (`OPT_OUT`), and JAX's
    backends not yet initialised (XLA reads its flags once)."""
    if environ.get(OPT_OUT, "1").strip() == "0":
        return False
    return not xla_bridge.backends_are_initialized()


def apply_cpu_flags(environ=os.environ) -> tuple[str, ...]:
    """Add `CPU_FLAGS` and `BACKEND_OPTIONS` to `environ["XLA_FLAGS"]` where safe;
    returns the flags and options added."""
    if not _settable(environ) or not _tested():
        return ()
    flags, added = merged_flags(environ.get("XLA_FLAGS", ""))
    if added:
        environ["XLA_FLAGS"] = flags
    return added


DEVICES_FLAG = "--xla_force_host_platform_device_count"
"""The number of CPU devices XLA makes (`apply_cpu_devices`)."""


def cpu_cores() -> int:
    """The cores this process may run on (its affinity), else the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


def apply_cpu_devices(environ=os.environ, cores: int | None = None) -> tuple[str, ...]:
    """Add `DEVICES_FLAG` = the process's cores to `environ["XLA_FLAGS"]` where safe
    (see the module's docstring); returns the flags added."""
    cores = cpu_cores() if cores is None else cores
    if cores <= 1 or DEVICES_FLAG in environ.get("XLA_FLAGS", "") or not _settable(environ):
        return ()
    flag = f"{DEVICES_FLAG}={cores}"
    environ["XLA_FLAGS"] = f"{environ.get('XLA_FLAGS', '').strip()} {flag}".strip()
    return (flag,)


def merged_flags(present: str) -> tuple[str, tuple[str, ...]]:
    """`present` XLA_FLAGS with each of `CPU_FLAGS` that it does not set appended, and
    each of `BACKEND_OPTIONS` that it does not set added to its (last)
    `--xla_backend_extra_options`, or to a new one; and those added. XLA adds up
    repeated `--xla_backend_extra_options`, so a key set in any of them is the
    user's. Values are read unquoted (`--xla_backend_extra_options=k=v,k2=v2`)."""
    added = tuple(f for f in CPU_FLAGS if f.split("=")[0] not in present)
    tokens = [*present.split(), *added]
    prefix = EXTRA_OPTIONS_FLAG + "="
    at = [i for i, t in enumerate(tokens) if t.startswith(prefix)]
    keys = {o.split("=")[0] for i in at for o in tokens[i][len(prefix):].split(",") if o}
    options = tuple(f"{k}={v}" for k, v in BACKEND_OPTIONS if k not in keys)
    if options:
        if at:
            last = tokens[at[-1]].rstrip(",")
            tokens[at[-1]] = last + ("" if last == prefix else ",") + ",".join(options)
        else:
            tokens.append(prefix + ",".join(options))
    return " ".join(tokens), added + options


def configure_cpu(environ=os.environ, *, devices: bool = True, warn: bool = True) -> tuple[str, ...]:
    """Give XLA's CPU backend the settings the console scripts run with: the older
    fusion emitter, each solve's loop compiled into one function, and (with `devices`)
    one CPU device per core the process may use. Call it before the first computation
    (after `import mtaps_jax` is fine); returns the flags and options it added.

    Without it the package's programs still carry the emitter setting
    (`COMPILER_OPTIONS`), but a single rollout runs 3x to 11x slower, and a batch runs
    on one device. After the first computation it changes nothing and warns (XLA has
    read its flags; `warn=False` for a caller that may come late on purpose, such as
    the commands called in-process). See the module's docstring for the conditions."""
    if warn and environ.get(OPT_OUT, "1").strip() != "0" and not _settable(environ):
        warnings.warn("mtaps_jax.configure_cpu() came after JAX's first computation, when XLA has read its "
                      "flags; nothing was changed. Call it at the start of the program.", stacklevel=2)
        return ()
    added = apply_cpu_flags(environ)
    return added + (apply_cpu_devices(environ) if devices else ())
