"""Gripper events from the shape of an end-effector path (a trace says where, not when to grasp).

Placing motions share one signature: the tool comes down to where the object goes, and what follows
(the retreat) rises. :func:`gripper_plan` finds that low point in the base-frame height profile and
says where to close, where to open and where to cut the path (see :class:`GripperConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.control.config import GripperConfig


@dataclass(frozen=True)
class GripperPlan:
    """Waypoint indices: ``grasp_index`` (close there, or None), ``release_index`` (open there, or None),
    ``end_index`` (the path is followed up to and including this waypoint)."""

    grasp_index: int | None
    release_index: int | None
    end_index: int


def low_points(heights: np.ndarray, rise_m: float) -> np.ndarray:
    """Indices i where the path later rises at least ``rise_m`` above heights[i] and heights[i] is the
    lowest point between the previous such rise and that rise (local minima that matter)."""
    z = np.asarray(heights, dtype=np.float64)
    out = []
    for i in range(len(z)):
        after = z[i:].max() - z[i]
        if after < rise_m:
            continue
        # i must be the minimum of its basin: no lower point before the next rise of rise_m.
        j = i + 1 + int(np.argmax(z[i + 1 :] - z[i] >= rise_m)) if i + 1 < len(z) else len(z)
        k = i
        while k > 0 and z[k - 1] - z[i] < rise_m:
            k -= 1
        if z[i] <= z[k:j].min() + 1e-12:
            out.append(i)
    return np.array(out, dtype=int)


def gripper_plan(
    heights: np.ndarray, starts_closed: bool, config: GripperConfig | None = None
) -> GripperPlan:
    """Where to grasp, release and stop along a path with base-frame TCP ``heights`` (S,) metres."""
    cfg = config or GripperConfig()
    z = np.asarray(heights, dtype=np.float64)
    last = len(z) - 1
    if cfg.mode == "keep":
        return GripperPlan(None, None, last)
    if cfg.mode == "release-at-end":
        return GripperPlan(None, last, last)
    lows = low_points(z, cfg.rise_m)
    grasp = None
    if starts_closed:
        # Not where it already is: a path that starts low, holding (a cloth's edge), releases at a low
        # point after it has left its start's height band, or at its end.
        left = np.flatnonzero(np.abs(z - z[0]) >= cfg.rise_m)
        lows = lows[lows >= (left[0] if len(left) else len(z))]
    else:
        grasp = int(lows[0]) if len(lows) else 0
        lows = lows[lows > grasp]
    if len(lows) == 0:
        return GripperPlan(grasp, last, last)
    release = int(lows[-1])
    return GripperPlan(grasp, release, release)
