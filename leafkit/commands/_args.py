"""argparse value types shared by the commands: a bad number is a usage error (exit 2) naming the value.

``type=seed`` and friends make argparse print, for example,
``leafkit synth: error: argument --seed: must be an integer >= 0, got '-1' (see 'leafkit synth --help')`` instead of letting
the value travel until a library call fails with a traceback.
"""

from __future__ import annotations

import argparse
import math


def _number(text: str, kind=float):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _ranged(kind, ok, want: str, doc: str):
    """An argparse type: a number of ``kind`` for which ``ok(value)`` holds, else "must be ``want``"."""

    def parse(text: str):
        value = _number(text, kind)
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value

    parse.__doc__ = doc
    return parse


seed = _ranged(int, lambda v: v >= 0, "an integer >= 0", "A random seed: an integer >= 0 (numpy refuses negative seeds).")
nonneg_int = _ranged(int, lambda v: v >= 0, "an integer >= 0", "A count that may be 0.")
positive_int = _ranged(int, lambda v: v >= 1, "an integer >= 1", "A count of at least 1.")
positive_float = _ranged(float, lambda v: v > 0, "a number > 0", "A size, a time or a distance: > 0.")
nonneg_float = _ranged(float, lambda v: v >= 0, "a number >= 0", "A number >= 0.")
unit_float = _ranged(float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]", "A share or a score: in [0, 1].")
score_threshold = _ranged(float, lambda v: 0.0 <= v < 1.0, "a number in [0, 1)",
                          "A minimum detection score: in [0, 1) (a score of 1 would keep no box).")
nms_iou = _ranged(float, lambda v: 0.0 < v <= 1.0, "a number in (0, 1]",
                  "An NMS overlap threshold: in (0, 1] (0 would suppress every overlapping box).")
resamples = _ranged(int, lambda v: 100 <= v <= 1_000_000, "an integer in [100, 1000000]",
                    "Bootstrap resamples: at least 100 (the interval needs them), at most a million (memory).")


def img_size(text: str):
    """A detector input size: S (a square) or WIDTHxHEIGHT (e.g. 384x288), each a multiple of 32 in [64, 2048]."""
    from leafkit.detect.data import input_size
    from leafkit.errors import InvalidParameter

    try:
        return input_size([_number(p.strip(), int) for p in text.lower().split("x")], 64, 2048)
    except (argparse.ArgumentTypeError, InvalidParameter):
        raise argparse.ArgumentTypeError(f"must be S or WIDTHxHEIGHT, each a multiple of 32 in [64, 2048] "
                                         f"(e.g. 320 or 384x288), got {text!r}") from None


angle_deg = _ranged(float, lambda v: 0.0 <= v <= 180.0, "an angle in [0, 180] degrees", "An angle in degrees, 0 to 180.")


def _field_value(name: str, kind, text: str):
    """``text`` as a value of the annotation ``kind`` (bool, int, float, str, ``X | None``, tuples)."""
    import types
    import typing

    args = typing.get_args(kind)
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        if type(None) in args and text.strip().lower() == "none":
            return None
        error = None
        for a in (a for a in args if a is not type(None)):  # the first type the text parses as (int | tuple: 320, 384,288)
            try:
                return _field_value(name, a, text)
            except argparse.ArgumentTypeError as e:
                error = error or e
        raise error
    if typing.get_origin(kind) is tuple:
        parts = [p for p in text.split(",") if p.strip()]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_field_value(name, args[0], p) for p in parts)
        if len(parts) != len(args):
            raise argparse.ArgumentTypeError(f"{name} takes {len(args)} comma-separated values, got {text!r}")
        return tuple(_field_value(name, a, p) for a, p in zip(args, parts, strict=True))
    if kind is bool:
        low = text.strip().lower()
        if low not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
            raise argparse.ArgumentTypeError(f"{name} takes true or false, got {text!r}")
        return low in ("true", "1", "yes", "on")
    if kind in (int, float):
        try:
            return _number(text, kind)
        except argparse.ArgumentTypeError as e:
            raise argparse.ArgumentTypeError(f"{name}: {e}") from None
    return text


def setting(load, exclude: dict[str, str] | None = None):
    """An argparse type for ``NAME=VALUE``: a field of a dataclass and its value, parsed by the field's
    annotation (``true``/``false``, numbers, ``none`` where the field may be None, tuples as ``1,2,3``).

    ``load()`` returns the dataclass; it is called at the first value, so that a command's module need
    not import it (torch) to build its parser.  Range checks stay with the dataclass (its
    ``__post_init__``); an unknown name is a usage error listing the known ones.  ``exclude`` maps the
    fields that a command sets with an option of its own to that option, which the error then names.
    """
    import dataclasses
    import typing

    def parse(text: str):
        cls = load()
        own = exclude or {}
        names = [f.name for f in dataclasses.fields(cls) if f.name not in own]
        key, eq, value = text.partition("=")
        key = key.strip()
        if not eq:
            raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
        if key in own:
            raise argparse.ArgumentTypeError(f"no {cls.__name__} setting {key!r} for --set: it has an option of "
                                             f"its own, {own[key]}")
        if key not in names:
            raise argparse.ArgumentTypeError(f"no {cls.__name__} setting {key!r}; the settings: {', '.join(names)}")
        return key, _field_value(key, typing.get_type_hints(cls)[key], value)

    parse.__doc__ = "A dataclass setting as NAME=VALUE."
    return parse
