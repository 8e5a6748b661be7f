"""Parametric CadQuery model of the end effector (thesis 2.2): parts, assembly, export, checks, renders.

>>> from leafkit import cad
>>> params = cad.load(overrides=["tray.holes=16"])
>>> tray = cad.build("tray", params)          # a cadquery.Workplane, mm
>>> report = cad.check(params)                # requirement checks measured on the geometry

CadQuery is imported lazily, inside the builders, so importing this package is cheap.
"""

from __future__ import annotations

from leafkit.cad.params import EndEffector, load, save
from leafkit.cad.parts import BOUGHT, BUILDERS, PRINTABLE, TITLES, build, solid


def check(params: EndEffector | None = None, **kwargs):
    """Measure the model and check requirements; see :func:`leafkit.cad.checks.check`."""
    from leafkit.cad.checks import check as _check

    return _check(params if params is not None else load(), **kwargs)


__all__ = ["EndEffector", "load", "save", "build", "solid", "check", "BUILDERS", "PRINTABLE", "BOUGHT", "TITLES"]
