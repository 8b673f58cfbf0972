"""What policies return and experts build: joint-space trajectories, and Cartesian waypoints for experts."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracegen.errors import InputError


@dataclass(frozen=True)
class JointTrajectory:
    """Position targets, one row per video frame (1 / fps seconds each).

    q: (S, n_arm) arm joint targets in radians.  opening: (S,) gripper opening command in [0, 1]
    (0 closed, 1 open).  events: optional ``(label, start, end)`` row ranges, ``[start, end)``.
    """

    q: np.ndarray
    opening: np.ndarray
    events: tuple[tuple[str, int, int], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        q = np.asarray(self.q, dtype=np.float64)
        opening = np.asarray(self.opening, dtype=np.float64)
        if q.ndim != 2 or opening.shape != (q.shape[0],):
            raise InputError(
                f"JointTrajectory: expected q (S, n) and opening (S,), got {q.shape} and {opening.shape}"
            )
        if not (np.isfinite(q).all() and np.isfinite(opening).all()):
            raise InputError("JointTrajectory: q and opening must be finite")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "opening", np.clip(opening, 0.0, 1.0))

    @property
    def num_steps(self) -> int:
        return int(self.q.shape[0])

    @classmethod
    def hold(cls, q: np.ndarray, opening: float, steps: int, label: str = "hold") -> JointTrajectory:
        """Stay at ``q`` for ``steps`` frames."""
        return cls(
            np.repeat(np.asarray(q, float)[None], steps, axis=0),
            np.full(steps, opening),
            ((label, 0, steps),),
        )

    @staticmethod
    def concatenate(parts: list[JointTrajectory]) -> JointTrajectory:
        """One trajectory from several, events shifted accordingly."""
        if not parts:
            raise InputError("JointTrajectory.concatenate: nothing to concatenate")
        events, offset = [], 0
        for p in parts:
            events += [(label, s + offset, e + offset) for label, s, e in p.events]
            offset += p.num_steps
        return JointTrajectory(
            np.concatenate([p.q for p in parts]), np.concatenate([p.opening for p in parts]), tuple(events)
        )


@dataclass(frozen=True)
class Waypoint:
    """A Cartesian target of the tool centre point, reached with a minimum-jerk profile.

    pos: (3,) world position in metres.  yaw: rotation of the hand about world z in radians (the TCP
    points straight down).  opening: gripper command held during the move.  duration_s: time to reach.
    """

    pos: tuple[float, float, float]
    yaw: float
    opening: float
    duration_s: float
    label: str

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise InputError(f"Waypoint {self.label!r}: duration_s must be > 0, got {self.duration_s}")


def min_jerk(t: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend s(t) = 10t³ - 15t⁴ + 6t⁵ for t in [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t * t)
