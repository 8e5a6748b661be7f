"""The exceptions leafkit raises for bad input.

Every error a user can cause (a bad option, a malformed file, a device that
does not answer) is a :class:`LeafkitError`.  Its message names the input,
what was expected and what was found, so that the CLI can print that one line
and exit with status 2 instead of a traceback.
"""

from __future__ import annotations


class LeafkitError(Exception):
    """Base class of every error leafkit raises for bad input or state."""


class InvalidParameter(LeafkitError, ValueError):
    """A parameter value is out of range or of the wrong kind."""


class FileFormatError(LeafkitError):
    """A file exists but its content is malformed (missing keys, wrong shapes...)."""


class DataNotFound(LeafkitError, FileNotFoundError):
    """An input file or folder that was named does not exist."""


class CalibrationError(LeafkitError):
    """Calibration cannot proceed (board not found, too few or degenerate views)."""


class DeviceError(LeafkitError):
    """Hardware that did not answer or is not there: the end effector, the GPS, a named GPU."""


class OutputError(LeafkitError, OSError):
    """An output cannot be written where it was asked for (a folder in the way, a file where a
    folder should be, no permission)."""


def check(condition: bool, message: str, exc: type[LeafkitError] = InvalidParameter) -> None:
    """Raise ``exc(message)`` unless ``condition`` holds."""
    if not condition:
        raise exc(message)


def positive(name: str, value: float, unit: str = "") -> float:
    """Return ``value`` as a float if it is finite and > 0, else raise InvalidParameter."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a positive number{_u(unit)}, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise InvalidParameter(f"{name} must be a positive number{_u(unit)}, got {value!r}")
    return v


def _u(unit: str) -> str:
    return f" ({unit})" if unit else ""
