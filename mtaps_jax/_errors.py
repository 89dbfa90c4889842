"""The package's errors."""


class ParameterError(ValueError):
    """A parameter, preset or option has a value outside its accepted range."""
