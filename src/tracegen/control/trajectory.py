"""Joint trajectories for a real controller: JSON (readable, self-describing) + npz (arrays).

A :class:`RobotTrajectory` is what ``tracegen execute`` writes and the TraceGen policy executes:
joint positions at sample times, the gripper as **explicit events** (open/close at a time), the TCP
targets the IK was asked for with the error it reached, and which waypoints were unreachable.

Files: ``STEM.json`` holds everything (arrays as nested lists) and ``STEM.npz`` the same arrays in
binary; either file loads alone. Both are written atomically; nothing is pickled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tracegen.errors import InputError
from tracegen.io import atomic_path, atomic_write_text

TRAJECTORY_FORMAT = "tracegen.joint_trajectory"
TRAJECTORY_VERSION = 1


@dataclass(frozen=True)
class GripperEvent:
    """At ``time_s`` command the gripper to ``opening`` in [0, 1] (``open`` = 1, ``close`` = 0)."""

    time_s: float
    action: Literal["open", "close"]
    opening: float

    def to_json(self) -> dict[str, Any]:
        return {"time_s": float(self.time_s), "action": self.action, "opening": float(self.opening)}


@dataclass
class RobotTrajectory:
    """A timed joint-space trajectory.

    times: (T,) seconds from the start, increasing.  q: (T, n) joint positions in radians.
    joint_names: n names.  gripper_events: explicit open/close commands, sorted by time.
    initial_opening: gripper opening in [0, 1] before the first event.
    tcp_targets: (T, 4, 4) ``T_base_tcp`` the IK aimed for.  position_error_m / rotation_error_rad: (T,)
    what it reached.  reachable: (T,) bool, False where the error exceeds the tolerance.
    meta: free-form JSON (robot, source trace, config, notes).
    """

    times: np.ndarray
    q: np.ndarray
    joint_names: list[str]
    gripper_events: list[GripperEvent] = field(default_factory=list)
    initial_opening: float = 1.0
    tcp_targets: np.ndarray | None = None
    position_error_m: np.ndarray | None = None
    rotation_error_rad: np.ndarray | None = None
    reachable: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64)
        self.q = np.asarray(self.q, dtype=np.float64)
        self.validate()

    @property
    def num_samples(self) -> int:
        return len(self.times)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    @property
    def unreachable_indices(self) -> np.ndarray:
        """Sample indices whose IK target was not reached within tolerance."""
        return np.zeros(0, int) if self.reachable is None else np.flatnonzero(~np.asarray(self.reachable))

    def opening_at(self, t: float | np.ndarray) -> np.ndarray:
        """Commanded gripper opening at time(s) ``t`` (the last event at or before ``t``)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.full(t.shape, float(self.initial_opening))
        for event in self.gripper_events:
            out[t >= event.time_s - 1e-9] = event.opening
        return out

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first inconsistency."""
        if self.times.ndim != 1 or len(self.times) == 0:
            raise InputError(f"trajectory.times: expected a non-empty (T,) array, got {self.times.shape}")
        if self.q.ndim != 2 or self.q.shape[0] != len(self.times):
            raise InputError(f"trajectory.q: expected shape ({len(self.times)}, n), got {self.q.shape}")
        if len(self.joint_names) != self.q.shape[1]:
            raise InputError(
                f"trajectory.joint_names: {len(self.joint_names)} names for {self.q.shape[1]} joints"
            )
        if not (np.isfinite(self.times).all() and np.isfinite(self.q).all()):
            raise InputError("trajectory: times or q contain NaN or inf")
        if len(self.times) > 1 and (np.diff(self.times) <= 0).any():
            raise InputError("trajectory.times: must be strictly increasing")
        times = [e.time_s for e in self.gripper_events]
        if times != sorted(times):
            raise InputError("trajectory.gripper_events: must be sorted by time")
        for name in ("position_error_m", "rotation_error_rad", "reachable"):
            value = getattr(self, name)
            if value is not None and np.asarray(value).shape != self.times.shape:
                raise InputError(
                    f"trajectory.{name}: expected shape {self.times.shape}, got {np.asarray(value).shape}"
                )
        if self.tcp_targets is not None and np.asarray(self.tcp_targets).shape != (len(self.times), 4, 4):
            raise InputError(f"trajectory.tcp_targets: expected shape ({len(self.times)}, 4, 4)")

    def to_sim(self, fps: float, settle_rows: int = 0):
        """The simulator's per-frame form (``tracegen.sim.trajectory.JointTrajectory``): one row every
        1/fps seconds, q linearly interpolated, the gripper opening from the events; ``settle_rows``
        extra rows hold the final command."""
        from tracegen.sim.trajectory import JointTrajectory

        if fps <= 0:
            raise InputError(f"fps: expected > 0, got {fps}")
        frame_times = np.arange(1, int(np.floor(self.duration_s * fps + 1e-9)) + 1) / fps
        if len(frame_times) == 0 or frame_times[-1] < self.duration_s - 1e-9:
            frame_times = np.append(frame_times, self.duration_s)
        frame_times = np.concatenate([frame_times, np.full(settle_rows, self.duration_s)])
        q = np.stack(
            [np.interp(frame_times, self.times, self.q[:, j]) for j in range(self.q.shape[1])], axis=1
        )
        return JointTrajectory(q, self.opening_at(frame_times), (("trace", 0, len(frame_times)),))

    # ----- files

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays = {"times": self.times, "q": self.q}
        for name in ("tcp_targets", "position_error_m", "rotation_error_rad", "reachable"):
            value = getattr(self, name)
            if value is not None:
                arrays[name] = np.asarray(value)
        return arrays

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {"format": TRAJECTORY_FORMAT, "version": TRAJECTORY_VERSION}
        data["joint_names"] = list(self.joint_names)
        data["initial_opening"] = float(self.initial_opening)
        data["gripper_events"] = [e.to_json() for e in self.gripper_events]
        data["duration_s"] = self.duration_s
        data["unreachable_samples"] = self.unreachable_indices.tolist()
        data.update({k: np.asarray(v).tolist() for k, v in self._arrays().items()})
        data["meta"] = self.meta
        return data

    def save(self, stem: str | Path) -> tuple[Path, Path]:
        """Write ``STEM.json`` and ``STEM.npz`` (atomically each). Returns both paths."""
        stem = Path(stem)
        if stem.suffix in (".json", ".npz"):
            stem = stem.with_suffix("")
        json_path, npz_path = stem.with_suffix(".json"), stem.with_suffix(".npz")
        text = json.dumps(self.to_json(), indent=1)
        with atomic_path(npz_path) as tmp:
            np.savez_compressed(
                tmp,
                **self._arrays(),
                joint_names=np.array(self.joint_names),
                events_json=np.array(json.dumps([e.to_json() for e in self.gripper_events])),
                initial_opening=np.array(self.initial_opening),
                meta_json=np.array(json.dumps(self.meta)),
                format_version=np.array(TRAJECTORY_VERSION),
            )
        atomic_write_text(json_path, text + "\n")
        return json_path, npz_path

    @classmethod
    def load(cls, path: str | Path) -> RobotTrajectory:
        """Read a ``.json`` or ``.npz`` written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: trajectory file not found")
        if path.suffix == ".json":
            try:
                data = json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise InputError(f"{path}: not valid JSON ({err.msg})") from None
            if not isinstance(data, dict) or data.get("format") != TRAJECTORY_FORMAT:
                found = data.get("format") if isinstance(data, dict) else type(data).__name__
                raise InputError(f"{path}: not a tracegen joint trajectory (format {found!r})")
            missing = sorted({"times", "q", "joint_names", "gripper_events", "initial_opening"} - set(data))
            if missing:
                raise InputError(f"{path}: joint trajectory lacks {missing}")
            try:
                events = [
                    GripperEvent(e["time_s"], e["action"], e["opening"]) for e in data["gripper_events"]
                ]
            except (KeyError, TypeError) as err:
                raise InputError(f"{path}: malformed gripper event ({err})") from None
            optional = {
                k: np.asarray(data[k])
                for k in ("tcp_targets", "position_error_m", "rotation_error_rad", "reachable")
                if k in data
            }
            return cls(
                data["times"],
                data["q"],
                list(data["joint_names"]),
                events,
                data["initial_opening"],
                meta=data.get("meta", {}),
                **optional,
            )
        if path.suffix == ".npz":
            try:
                with np.load(path, allow_pickle=False) as f:
                    names = set(f.files)
                    if (
                        not {"times", "q", "joint_names", "events_json", "initial_opening", "meta_json"}
                        <= names
                    ):
                        raise InputError(f"{path}: not a tracegen joint trajectory")
                    events = [
                        GripperEvent(e["time_s"], e["action"], e["opening"])
                        for e in json.loads(str(f["events_json"]))
                    ]
                    optional = {
                        k: f[k]
                        for k in ("tcp_targets", "position_error_m", "rotation_error_rad", "reachable")
                        if k in names
                    }
                    return cls(
                        f["times"],
                        f["q"],
                        [str(n) for n in f["joint_names"]],
                        events,
                        float(f["initial_opening"]),
                        meta=json.loads(str(f["meta_json"])),
                        **optional,
                    )
            except (ValueError, OSError) as err:
                if isinstance(err, InputError):
                    raise
                raise InputError(f"{path}: cannot read trajectory ({err})") from None
        raise InputError(f"{path}: trajectory files end in .json or .npz")
