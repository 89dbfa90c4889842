"""The machine's available memory, and the check a command makes against it before it
allocates its big arrays: a batch's saved trajectories, a long run's samples, a sea's
series and tables. Each command estimates its peak from the sizes it is about to
create (runs x samples x floats a sample x bytes a float, plus the tabulated seas'
knots) and calls `check_memory`, which refuses a job the machine cannot hold, before
anything compiles, where the job would otherwise swap or be killed part way.

The fixed caps stay beside it (`model.simulate.MAX_SAMPLES`, `sea.states.
MAX_SERIES_SAMPLES`, `analysis.batch.CHUNK_BYTES`): they bound what any machine is
asked for; this check adds the machine's own memory. Nothing here runs on import."""

from __future__ import annotations

import os

from ._errors import ParameterError

MEMINFO = "/proc/meminfo"


def available_bytes() -> int | None:
    """The memory available to a new job, bytes: Linux's `MemAvailable` (free memory and
    the page cache the kernel can give back), else the machine's physical memory
    (`os.sysconf`), else None (unknown: no check is made)."""
    try:
        with open(MEMINFO) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return pages * size if pages > 0 and size > 0 else None


def size_text(n: float) -> str:
    """Bytes as a person reads them: `7.68 GB`, `312 MB` (powers of 1000)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(needed: float, what: str, fixes: str) -> None:
    """Raise `ParameterError` when `needed` bytes, the estimated peak of `what`, exceed
    the memory the machine has available (`available_bytes`), naming both and `fixes`,
    the options that make the job smaller; nothing when the memory is unknown."""
    available = available_bytes()
    if available is None or needed <= available:
        return
    raise ParameterError(
        f"{what} needs about {size_text(needed)} of memory at its peak, more than the {size_text(available)} this "
        f"machine has available; {fixes}")
