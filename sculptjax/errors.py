"""The exception hierarchy every sculptjax module raises.

Each message says what was wrong, where, and what to do. The CLI prints the message on one line
and exits with status 2 (see ``sculptjax.cli``).
"""

from __future__ import annotations

__all__ = [
    "SculptError",
    "InputError",
    "ConfigError",
    "WeightsError",
    "MissingWeightsError",
    "NumericalError",
]


class SculptError(Exception):
    """Base class of every error sculptjax raises on purpose."""


class InputError(SculptError, ValueError):
    """Bad user input: a missing or unreadable file, an array of the wrong shape, a bad index."""


class ConfigError(SculptError, ValueError):
    """A config or edit spec that names an unknown key, has a wrong type or an invalid value."""


class WeightsError(SculptError, ValueError):
    """A weight file or folder that is malformed: missing, extra or mis-shaped keys, pickles."""


class MissingWeightsError(WeightsError, FileNotFoundError):
    """The weights a stage needs are not on this machine (they are never downloaded)."""


class NumericalError(SculptError, ArithmeticError):
    """A computation produced NaN/inf or failed to converge."""
