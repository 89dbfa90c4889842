"""XLA settings for the simulator's programs on the CPU.

The vector field is a few hundred scalar operations, so on the CPU its cost is the
number and kind of kernels XLA emits, not arithmetic. XLA's newer CPU fusion emitters
(on by default since jaxlib 0.5) compile its forward-mode derivative to kernels that
cost several times those of the older elemental emitter: measured on this project's
2-core machine (jaxlib 0.10.2, docs/performance.md, "XLA's CPU emitters"), the
forward-mode Jacobian of a 60 s prototype run takes 7x less time with
`--xla_cpu_use_fusion_emitters=false`, a full-scale batch 9x less, a reverse-mode
gradient 1.3x less and the rigid clamp's rollout 1.9x less; the elastic joint's
rollout and a prototype batch were within the run-to-run spread. The results agree
to round-off (the exact law's kinks aside, where two compilations may take different
valid step sequences). The flag only affects XLA's CPU backend; it is set in
`os.environ`, so child processes inherit it.

`apply_cpu_flags` adds the flag to `XLA_FLAGS` when `mtaps_jax` is imported, before
any computation, unless

- `XLA_FLAGS` already sets it (yours wins),
- the environment sets `MTAPS_XLA_DEFAULTS=0`,
- the installed jaxlib is outside `TESTED_JAXLIB` (an XLA that does not know a flag
  aborts the process, so the flag is only given to versions it was measured on), or
- JAX's backends are already initialised (a computation ran before the import): XLA
  reads its flags once, so the setting would not take effect; nothing is changed.

`apply_cpu_devices`, which the console scripts (`mtaps`, `tune`) call before they
parse their options, gives XLA's CPU backend one device per core the process may
use (`--xla_force_host_platform_device_count`), under the same conditions but the
jaxlib versions (the flag is old and stable). XLA runs a small vectorised program
such as a batch of simulations on about one core; spread over the devices
(`_batch.spread`, `evaluate_batch`), a tune's and a batch evaluation's members run
on every core: a refinement step of the full-scale tune measured 1.9x faster on two
(docs/performance.md, "Batches across the CPU's cores"). A library user asks for it
with the same flag in XLA_FLAGS before JAX starts.
"""

from __future__ import annotations

import os

CPU_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)
"""Added to XLA_FLAGS (see the module's docstring)."""
OPT_OUT = "MTAPS_XLA_DEFAULTS"
"""Set to 0 to leave XLA_FLAGS as it is."""
TESTED_JAXLIB = ((0, 10), (0, 11))
"""jaxlib versions [from, to) that know `CPU_FLAGS` and were measured with them."""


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
    """Add `CPU_FLAGS` to `environ["XLA_FLAGS"]` where safe; returns the flags added."""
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
    those added."""
    added = tuple(f for f in CPU_FLAGS if f.split("=")[0] not in present)
    return " ".join([present.strip(), *added]).strip(), added
