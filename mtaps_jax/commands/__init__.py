"""The `mtaps` command line: simulate, batch-eval, identify, tune, operability, gains, params,
safety, sea, rao, reproduce, animate.

One module per command behind one entry point (`main`), sharing `_common`.

Errors in the input (`ParameterError`) exit with status 2 and a one-line message
naming what is wrong (no traceback); a failure at run time (`SolveError`: a failed
solve, a fit or a tune that cannot be carried out) exits with status 3; any other
exception is a bug and keeps its traceback; a result that completed but is
not to be trusted (outside the model's validity, or a fit that does not fit) is
reported with warnings on stderr, and exits with status 4 under `--strict`; a tune
whose verified gains violate a constraint exits with status 5.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from importlib import metadata
from typing import Any, cast

import jax

from .._errors import ParameterError, SolveError
from .._xla import configure_cpu
from . import animate, batch_eval, gains, identify, operability, params, rao, reproduce, safety, sea, simulate, tune
from ._common import (  # noqa: F401 (re-exported)
    EXIT_BAD_INPUT,
    EXIT_SOLVE_FAILED,
    EXIT_UNTRUSTED,
    EXIT_VIOLATED,
    failure_advice,
)

COMMANDS = (simulate, batch_eval, params, identify, tune, operability, gains, safety, sea, rao, reproduce, animate)
"""Each command's module: `add_parser(subparsers)` declares its options, `run(args)`
returns its exit status."""


EXIT_INTERRUPTED = 130
"""Ctrl-C: 128 + SIGINT, as a shell reports it."""
EXIT_BROKEN_PIPE = 141
"""Standard output closed early (`mtaps params | head`): 128 + SIGPIPE."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as `ParameterError`: one line naming the option and the
    command's --help, exit status 2, like every other input error."""

    def error(self, message):
        raise ParameterError(f"{self.prog}: {message} (see `{self.prog} --help`)")


def parse(argv) -> argparse.Namespace:
    """The command line to options; an option the command does not take is an error
    naming it (not ignored)."""
    args, extra = build_parser().parse_known_args(argv)
    if extra:
        raise ParameterError(
            f"mtaps {args.command} does not take {' '.join(extra)}; see `mtaps {args.command} --help` for its options"
        )
    return args


def _version() -> str:
    """The installed package's version, with JAX's and diffrax's."""
    def of(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "unknown"

    return f"{of('mtaps-jax')} (jax {of('jax')}, diffrax {of('diffrax')})"


def build_parser() -> argparse.ArgumentParser:
    assert __doc__ is not None  # its first paragraph describes the program
    ap = _Parser(prog="mtaps", description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--version", action="version", version=f"mtaps {_version()}",
                    help="print the package's version and exit")
    sub = ap.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return ap


@contextlib.contextmanager
def error_checks_as_nan():
    """equinox's error checks in their NaN mode for the command's duration, its earlier
    mode restored after. diffrax checks its save times with an equinox check, which in
    equinox's default mode is a host callback, and a program holding one is never
    stored by JAX's persistent compilation cache: with it resolved to NaN, a command
    run twice compiles once. The commands lose no check: their save times are checked
    on the host and inside `simulate` (`BAD_TIMES`), every run's status is checked,
    and the package's own checks name their mode. The library never sets the mode; a
    program of a user's own may set `EQX_ON_ERROR=nan` in its environment for the same
    effect."""
    errors = cast(Any, sys.modules.get("equinox._errors"))  # its mode is a module attribute
    before = getattr(errors, "EQX_ON_ERROR", None)
    if before is None:  # another equinox: its checks stay as they are
        yield
        return
    errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        errors.EQX_ON_ERROR = before


def configure_process() -> None:
    """What the console scripts set before any computation: float64, and XLA's CPU
    settings (`_xla`: the older emitter, each solve's loop compiled into one
    function, one CPU device per core, so that a batch spreads over the cores); each
    left as it is where the user set it or JAX has already started."""
    jax.config.update("jax_enable_x64", True)
    configure_cpu(warn=False)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    configure_process()
    args = None
    try:
        args = parse(argv)
        if getattr(args, "from_file", None):
            args = simulate.expand_from(argv, args, parse)
        args.argv = argv
        with error_checks_as_nan():
            return args.func(args)
    except ParameterError as err:
        print(f"mtaps: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("mtaps: interrupted; no output file was written or left half-written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return EXIT_BROKEN_PIPE
    except SolveError as err:  # a failure at run time (a run, a fit, a tune): its first line
        line = str(err).splitlines()[0].split(" Raise SolverConfig")[0]  # the library's remedies, in the command line's words below
        print(f"mtaps: error: {line}{failure_advice(args)}", file=sys.stderr)
        return EXIT_SOLVE_FAILED
