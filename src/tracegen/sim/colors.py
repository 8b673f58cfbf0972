"""The simulation suite's one colour table (RGB in [0, 1]), shared by the evaluation tasks and the
pretraining families; which names each may use (held-out targets, family palettes) is decided there."""

from __future__ import annotations

COLORS: dict[str, tuple[float, float, float]] = {
    "purple": (0.5, 0.2, 0.7),
    "red": (0.85, 0.15, 0.15),
    "green": (0.2, 0.7, 0.25),
    "blue": (0.15, 0.35, 0.9),
    "yellow": (0.95, 0.85, 0.15),
    "orange": (0.95, 0.5, 0.1),
    "pink": (0.95, 0.45, 0.7),
    "white": (0.95, 0.95, 0.95),
    "cyan": (0.2, 0.8, 0.85),
    "tennis": (0.8, 0.95, 0.2),
    "cardboard": (0.62, 0.45, 0.28),
    "charcoal": (0.2, 0.22, 0.26),
    "navy": (0.12, 0.16, 0.35),
    "teal": (0.1, 0.55, 0.55),
    "black": (0.08, 0.08, 0.08),
    "grey": (0.55, 0.55, 0.57),
    "magenta": (0.85, 0.2, 0.6),
    "gold": (0.85, 0.68, 0.2),
    "brown": (0.4, 0.25, 0.12),
    "lime": (0.65, 0.95, 0.3),
    "sky": (0.55, 0.75, 0.95),
    "beige": (0.9, 0.83, 0.68),
    "olive": (0.5, 0.5, 0.15),
    "maroon": (0.45, 0.08, 0.2),
}


def rgba(color: str, alpha: float = 1.0) -> list[float]:
    """``[r, g, b, alpha]`` of a named colour (for ``MjSpec`` geoms)."""
    return [*COLORS[color], alpha]
