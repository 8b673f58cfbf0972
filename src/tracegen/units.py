"""Named units of stored depth. Conversions happen once, at the reader (docs/design.md §2)."""

from __future__ import annotations

import math

from tracegen.errors import InputError

DEPTH_UNITS_M: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "0.1mm": 1e-4, "100um": 1e-4}
"""Metres per stored depth value, by name."""


def depth_unit_m(unit: str | float, where: str = "depth") -> float:
    """Metres per stored depth value from a name (``m``, ``cm``, ``mm``, ``0.1mm``) or a positive number.

    Raises :class:`InputError` naming ``where`` for an unknown name or a non-positive number.
    """
    if isinstance(unit, (int, float)) and not isinstance(unit, bool):
        value = float(unit)
    else:
        text = str(unit).strip().lower()
        if text in DEPTH_UNITS_M:
            return DEPTH_UNITS_M[text]
        try:
            value = float(text)
        except ValueError:
            names = ", ".join(DEPTH_UNITS_M)
            raise InputError(
                f"{where}: unknown depth unit {unit!r}; use {names} or metres per value (0.001)"
            ) from None
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"{where}: depth unit must be a positive number of metres per value, got {unit!r}")
    return value
