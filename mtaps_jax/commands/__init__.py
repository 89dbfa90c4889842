"""The `mtaps` command line: simulate, batch-eval, identify, params, safety.

One module per command behind one entry point (`main`), sharing `_common`.

Errors in the input exit with status 2 and a one-line message naming what is wrong
(no traceback); a failed solve exits with status 3; a result that completed but is
not to be trusted (outside the model's validity, or a fit that does not fit) is
reported with warnings on stderr, and exits with status 4 under `--strict`.
"""

from __future__ import annotations

import argparse
import logging
import sys

from .._params import ParameterError
from . import batch_eval, identify, params, safety, simulate
from ._common import EXIT_BAD_INPUT, EXIT_SOLVE_FAILED, EXIT_UNTRUSTED  # noqa: F401 (re-exported)

COMMANDS = (simulate, batch_eval, params, identify, safety)
"""Each command's module: `add_parser(subparsers)` declares its options, `run(args)`
returns its exit status."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mtaps", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    # A solver failure raises through a JAX callback, which also logs its traceback;
    # the command reports the failure itself, in one line.
    logging.getLogger("jax._src.callback").setLevel(logging.CRITICAL)
    try:
        if getattr(args, "from_file", None):
            args = simulate.expand_from(argv, args, build_parser().parse_args)
        args.argv = argv
        return args.func(args)
    except ParameterError as err:
        print(f"mtaps: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # the solver's own error, raised at run time
        text = str(err)
        if "mtaps_jax:" not in text:
            raise
        print(f"mtaps: error: {text[text.index('mtaps_jax:'):].splitlines()[0]}", file=sys.stderr)
        return EXIT_SOLVE_FAILED
