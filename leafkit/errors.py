"""The exceptions leafkit raises for bad input.

Every error a user can cause (a bad option, a malformed file, a device that
does not answer) is a :class:`LeafkitError`.  Its message names the input,
what was expected and what was found, so that the CLI can print that one line
and exit with status 2 instead of a traceback.
"""

from __future__ import annotations

import contextlib
import math
import numbers
from collections.abc import Iterator
from typing import Any


class LeafkitError(Exception):
    """Base class of every error leafkit raises for bad input or state."""

    def _render_traceback_(self) -> list[str]:
        """IPython and Jupyter show this instead of the traceback: the message says what is wrong
        (a notebook's bad parameter reads as one line, as on the command line)."""
        return [f"{type(self).__name__}: {self}"]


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


def choice(name: str, value: Any, options) -> Any:
    """Return ``value`` if it is one of ``options`` (a sequence, or a mapping's keys), else raise
    InvalidParameter naming them."""
    try:
        ok = value in options
    except TypeError:  # an unhashable value looked up in a mapping
        ok = False
    if not ok:
        raise InvalidParameter(f"{name} must be one of {', '.join(map(str, options))}, got {value!r}")
    return value


@contextlib.contextmanager
def parameters_cell() -> Iterator[None]:
    """A notebook's setup cell checks its parameters inside this block: any LeafkitError becomes one
    InvalidParameter line, ``parameters cell: <what is wrong>``."""
    try:
        yield
    except LeafkitError as exc:
        raise InvalidParameter(f"parameters cell: {exc}") from None


def check(condition: bool, message: str, exc: type[LeafkitError] = InvalidParameter) -> None:
    """Raise ``exc(message)`` unless ``condition`` holds."""
    if not condition:
        raise exc(message)


def positive(name: str, value: float, unit: str = "") -> float:
    """Return ``value`` as a float if it is finite and > 0, else raise InvalidParameter."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer past a float's range
        raise InvalidParameter(f"{name} must be a positive number{_u(unit)}, got {value!r:.40}") from None
    if not math.isfinite(v) or v <= 0:
        raise InvalidParameter(f"{name} must be a positive number{_u(unit)}, got {value!r}")
    return v


def is_real(value: Any) -> bool:
    """A real number, numpy scalars included; not a bool (``True`` is not a length)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def number(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    integer: bool = False,
    none: bool = False,
) -> Any:
    """``value`` checked to be a finite number in [low, high] ((low, high] with ``low_open``), an
    integer with ``integer``, or ``None`` with ``none``; else InvalidParameter naming ``name``.

    Booleans and strings are refused (``True`` is not a count, ``"3"`` not a number): a NaN or a
    wrong type would otherwise pass every comparison silently.  Returns the value as an int
    (``integer``) or a float.
    """
    if value is None and none:
        return None
    if integer:
        kind = f"an integer >= {low:g}" if high == math.inf else f"an integer from {low:g} to {high:g}"
    elif high != math.inf:
        kind = f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"
    elif low != -math.inf:
        kind = f"a number {'>' if low_open else '>='} {low:g}"
    else:
        kind = "a finite number"
    what = f"{name} must be {kind}{' (or None)' if none else ''}, got {value!r}"
    if isinstance(value, bool | str | bytes):
        raise InvalidParameter(what)
    if integer and isinstance(value, numbers.Integral):  # exact, however large (a float keeps 53 bits)
        if int(value) < low or int(value) > high:
            raise InvalidParameter(what)
        return int(value)
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidParameter(what) from None
    if not math.isfinite(v) or (v <= low if low_open else v < low) or v > high or (integer and v != int(v)):
        raise InvalidParameter(what)
    return int(v) if integer else v


def _u(unit: str) -> str:
    return f" ({unit})" if unit else ""


def yaml_problem(exc: BaseException) -> str:
    """A PyYAML error in one line: ``at line L, column C: problem`` (its own text spans several lines,
    with the offending line and a caret, which does not fit the CLI's one-line errors)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or (str(exc).splitlines() or [type(exc).__name__])[0]
    at = f"at line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{at}{problem}"
