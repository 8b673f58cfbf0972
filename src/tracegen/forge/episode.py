"""The one type every source produces: an :class:`Episode`, a lazily streamed sequence of frames.

Frames are read on demand (``iter_frames``) so long videos never sit in memory whole. Everything
follows docs/design.md: uint8 RGB (H, W, 3), float32 depth in metres with 0 meaning "no measurement",
intrinsics K (3, 3) in pixels, poses ``T_world_cam`` (4, 4) mapping camera to world coordinates.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracegen.errors import InputError


@dataclass(frozen=True)
class Event:
    """A labelled frame range ``[start, end)`` of an episode (e.g. ``reach`` 0-12), with what is said of
    that span when it differs from the episode's instructions (a subtask's, e.g. "put the red block in
    the left bin" within "sort the blocks by colour")."""

    label: str
    start: int
    end: int
    instructions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.start < 0 or self.end <= self.start:
            raise InputError(
                f"event {self.label!r}: expected 0 <= start < end, got [{self.start}, {self.end})"
            )


@dataclass
class Frame:
    """One frame of an episode.

    index: frame number in the source episode.  rgb: (H, W, 3) uint8.
    depth: (H, W) float32 metres (0 = no measurement) or None.  K: (3, 3) or None.
    T_world_cam: (4, 4) camera pose or None.
    ee_world: (3,) the end-effector's (tool centre point's) position in the same world frame, metres, when
        the recording logs it (robot proprioception), or None.
    """

    index: int
    rgb: np.ndarray
    depth: np.ndarray | None = None
    K: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    ee_world: np.ndarray | None = None


@dataclass(frozen=True)
class EpisodeRef:
    """A picklable pointer to one episode (what worker processes receive).

    kind: source kind (``video``, ``images``, ``rgbd``, ``sim``, ``lerobot``, ``released``).
    path: file or folder.  source: dataset name.  name: episode name inside the source.
    options: kind-specific extras (LeRobot episode index and camera key, depth unit, ...).
    """

    kind: str
    path: str
    source: str
    name: str
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def episode_id(self) -> str:
        """Dataset-unique episode key: ``<source>.<name>`` with unsafe characters replaced."""
        return safe_id(f"{self.source}.{self.name}")

    def option(self, key: str, default: Any = None) -> Any:
        return dict(self.options).get(key, default)


def safe_id(text: str) -> str:
    """``text`` with every character outside [A-Za-z0-9_.-] replaced by ``_`` (no slashes in ids)."""
    out = re.sub(r"[^A-Za-z0-9_.\-]+", "_", text).strip("_")
    return out or "episode"


@dataclass
class Episode:
    """A manipulation episode with lazily read frames and its annotations.

    episode_id: dataset-unique key.  source / kind: dataset name and source kind.
    fps: frames per second of the source.  image_size: (W, H) of the source frames.
    num_frames: frame count, or None when the container does not say (streamed to the end).
    has_depth: frames carry depth in metres.  embodiment: ``human``, ``fr3``, ...
    instructions: human-written instructions from the source (kept and augmented).
    events: labelled frame ranges.  metadata: free-form JSON-able extras.
    reader: callable returning an iterator of :class:`Frame` (fresh iterator per call).
    """

    episode_id: str
    source: str
    kind: str
    fps: float
    image_size: tuple[int, int]
    num_frames: int | None
    has_depth: bool
    reader: Callable[[], Iterator[Frame]]
    embodiment: str = ""
    instructions: list[str] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    has_intrinsics: bool = False
    has_poses: bool = False

    def __post_init__(self) -> None:
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
            raise InputError(f"episode {self.episode_id}: fps must be a positive number, got {fps!r}")

    def iter_frames(self, max_frames: int | None = None) -> Iterator[Frame]:
        """Frames in order, read on demand (at most ``max_frames``)."""
        for count, frame in enumerate(self.reader()):
            if max_frames is not None and count >= max_frames:
                return
            yield frame

    def instructions_for(self, start: int, end: int) -> list[str]:
        """What is said of the frames ``[start, end)``: the instructions of the shortest event that holds
        the whole span and has its own (a subtask's), else the episode's."""
        spans = [e for e in self.events if e.instructions and e.start <= start and end <= e.end]
        if spans:
            return list(min(spans, key=lambda e: e.end - e.start).instructions)
        return list(self.instructions)

    def describe(self) -> str:
        w, h = self.image_size
        frames = "?" if self.num_frames is None else str(self.num_frames)
        depth = "RGB-D" if self.has_depth else "RGB"
        return f"{self.episode_id}: {self.kind} {w}x{h} {depth}, {frames} frames at {self.fps:g} fps"
