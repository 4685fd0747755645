"""Exceptions raised by flexjax before anything is compiled.

Structural problems (wrong shapes, unknown options, NaN in concrete inputs, contradictory limits)
raise these; problems that depend on traced values are reported per instance through
`flexjax.qp.Status` instead.
"""


class FlexjaxError(ValueError):
    """Base class of all flexjax errors."""


class ConfigError(FlexjaxError):
    """An `MPCConfig` (or solver/sweep option) is invalid."""


class ParamsError(FlexjaxError):
    """A `Params` pytree has a wrong shape or an invalid value."""


class StateError(FlexjaxError):
    """A gait state has a wrong shape or an invalid value."""
