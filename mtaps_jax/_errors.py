"""The package's errors, and the check that JAX runs in float64.

Bad input is a `ParameterError` (a `ValueError`: exit status 2 at the command line),
raised before anything compiles; a failure at run time is a `SolveError` or one of
its kinds (`FitError`, `TuneError`: exit status 3); a JAX set up without float64 is a
`ConfigurationError`."""

from typing import Any, cast

import jax


class ParameterError(ValueError):
    """A parameter, preset or option has a value outside its accepted range."""


class SolveError(RuntimeError):
    """A run that failed: its parameters were out of range, the solver stopped before
    the end time, or the solution diverged (`Trajectory.status`). The command line
    reports it, and each failure below, in one line with exit status 3."""


class FitError(SolveError):
    """An identification the model cannot carry out: it fails to solve at every
    start, at the fitted parameters, or on a validation record."""


class TuneError(SolveError):
    """A tune whose objective or gradient is not finite: a run of its batch diverged."""


class ConfigurationError(RuntimeError):
    """JAX is set up in a way the package cannot work with (float64 switched off)."""


X64_LINE = 'jax.config.update("jax_enable_x64", True)'
"""The one line a program adds, before it makes any array, to run the package."""


def require_x64(what: str) -> None:
    """Raise `ConfigurationError` unless JAX's float64 is on: the presets' parameters,
    the solver's default state and identification are float64 (a float32 run casts
    them, `as_dtype`). The package itself never switches it on."""
    if not cast(Any, jax.config).jax_enable_x64:  # an option JAX's Config sets at run time
        raise ConfigurationError(
            f"mtaps_jax.{what} needs JAX's float64, which is off: add `{X64_LINE}` at the top of your "
            "program, before it makes any array (the mtaps and tune commands and the tests do this)"
        )
