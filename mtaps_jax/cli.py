"""The `mtaps` console script's entry point (`mtaps_jax.cli:main`); each command lives
in its own module of `mtaps_jax.commands`."""

from __future__ import annotations

import sys

from .commands import EXIT_BAD_INPUT, EXIT_SOLVE_FAILED, EXIT_UNTRUSTED, build_parser, main  # noqa: F401
from .commands._common import bent_start_warning, parse_initial_deg  # noqa: F401
from .commands.simulate import RERUN_KEYS, rerun_argv  # noqa: F401


def tune(argv=None) -> int:
    """The `tune` console script: `mtaps tune` under its own name."""
    return main(["tune", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
