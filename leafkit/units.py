"""Unit conversions, in one place.  Inside leafkit everything is SI."""

from __future__ import annotations

import math

G = 9.80665  # standard gravity, m/s^2
NEWTON_PER_OZF = 0.27801385095  # 1 ounce-force in newtons (avoirdupois ounce x g)
MM = 1e-3
UM = 1e-6
MPA = 1e6


def n_to_ozf(newtons: float) -> float:
    """Newtons to ounce-force."""
    return newtons / NEWTON_PER_OZF


def ozf_to_n(ozf: float) -> float:
    """Ounce-force to newtons."""
    return ozf * NEWTON_PER_OZF


def mm_to_m(mm: float) -> float:
    return mm * MM


def m_to_mm(m: float) -> float:
    return m / MM


def deg(rad: float) -> float:
    return math.degrees(rad)


def rad(degrees: float) -> float:
    return math.radians(degrees)
