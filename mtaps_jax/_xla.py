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
  every batch reduced to metrics in the loop compiles so:
  a 60 s prototype rollout with the elastic joint runs 6.9x faster, the reverse
  gradient 4.5x, the forward-mode Jacobian 3.8x (side by side), an identification
  fit 5x once compiled (against the full benchmark of the day before), and a tabulated (irregular or recorded) sea no longer costs more than a
  regular one; the rollout's compile time is unchanged, the forward-mode Jacobian's
  first call 1.24x longer. The one function runs on one thread:
  a batch of thousands of runs vmapped on one XLA device no longer spreads its large
  kernels over the cores (on 2 cores, N = 4,096 ran at 0.6x to 0.8x with the explicit
  solvers, the Rosenbrock solvers' as fast, and the tuner's batch of 64 at 0.6x), while batches spread over one device per core, as the console
  scripts run them (`apply_cpu_devices`), ran as fast or faster (a tune's refinement
  step 1.03x, its verification 1.46x, `batch-eval` 1.17x). A library user running
  large batches on one device gives XLA a device per core (below) or opts out.

The results agree to round-off (the exact law's kinks aside, where two compilations
may take different valid step sequences). A single solve and the same solve in a
vmapped `simulate` (whose loop keeps the thunk runtime) differ by that round-off,
which can flip a step's acceptance: their step sequences may differ within the
tolerance. The settings only affect XLA's CPU backend;
they are set in `os.environ`, so child processes inherit them.

`apply_cpu_flags` adds them to `XLA_FLAGS` when `mtaps_jax` is imported, before any
computation (the backend option into an `--xla_backend_extra_options` already given,
beside the options it sets), each unless

- `XLA_FLAGS` already sets it (yours wins),
- the environment sets `MTAPS_XLA_DEFAULTS=0`,
- the installed jaxlib is outside `TESTED_JAXLIB` (an XLA that does not know a flag
  aborts the process, so the settings are only given to versions they were measured
  on), or
- JAX's backends are already initialised (a computation ran before the import): XLA
  reads its flags once, so the setting would not take effect; nothing is changed.

`apply_cpu_devices`, which the console scripts (`mtaps`, `tune`) call before they
parse their options, gives XLA's CPU backend one device per core the process may
use (`--xla_force_host_platform_device_count`), under the same conditions but the
jaxlib versions (the flag is old and stable). XLA runs a small vectorised program
such as a batch of simulations on about one core; spread over the devices
(`analysis.batch.spread`, `evaluate_batch`), a tune's and a batch evaluation's members run
on every core: a refinement step of the full-scale tune measured 1.9x faster on two
(docs/performance.md, "Batches across the CPU's cores"). A library user asks for it
with the same flag in XLA_FLAGS before JAX starts.
"""

from __future__ import annotations

import os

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


def _settable(environ) -> bool:
    """Whether XLA_FLAGS may still be changed: not opted out (`OPT_OUT`), and JAX's
    backends not yet initialised (XLA reads its flags once)."""
    if environ.get(OPT_OUT, "1").strip() == "0":
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover (jax is a dependency)
        return False
    return not xla_bridge.backends_are_initialized()


def apply_cpu_flags(environ=os.environ) -> tuple[str, ...]:
    """Add `CPU_FLAGS` and `BACKEND_OPTIONS` to `environ["XLA_FLAGS"]` where safe;
    returns the flags and options added."""
    if not _settable(environ):
        return ()
    import jaxlib

    lo, hi = TESTED_JAXLIB
    if not lo <= _version(jaxlib.__version__) < hi:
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
