"""More camera rigs for the cross-embodiment corpus: a hand-held phone and a head-mounted (egocentric) view.

Both subclass :class:`tracegen.sim.camera.CameraRig`, so :class:`~tracegen.sim.env.SimEnv` moves them per
frame and records ``T_world_cam`` per frame, which the ground truth uses to express every point in the
query camera (static points then stay fixed in the reference camera while the camera moves).

- :class:`HandheldCameraRig`: a third-person placement (the suite's ranges) plus a smooth random walk of
  the eye and of the look-at point (Ornstein-Uhlenbeck processes) and a small, fast rotational shake.
- :class:`EgocentricCameraRig`: a head above and behind the hand looking down at the work, with slow head
  sway, and a gaze that follows a body (the hand) with lag, read from the simulator state when the rig is
  applied each frame.
Field of view ranges differ per rig (a phone's main camera, a head camera's wide lens).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracegen.sim.camera import CameraRig, look_at_pose
from tracegen.sim.config import CameraConfig


@dataclass(frozen=True)
class WalkConfig:
    """Random-walk and shake parameters of a moving camera (metres / radians per frame at 10 fps).

    eye_std_m / target_std_m: per-frame noise of the OU walks of the eye and the look-at point;
    pull: OU pull towards the start (0 = free random walk, 1 = no walk).  shake_std_rad: per-frame std
    of the rotational shake; shake_smooth_frames: its moving-average window.  frames: precomputed length
    (later frames hold the last pose).
    """

    eye_std_m: float = 0.006
    target_std_m: float = 0.004
    pull: float = 0.03
    shake_std_rad: float = 0.004
    shake_smooth_frames: int = 2
    frames: int = 400


def _ou_walk(rng: np.random.Generator, n: int, std: float, pull: float) -> np.ndarray:
    """(n, 3) Ornstein-Uhlenbeck walk starting at 0; first differences are smoothed once for smoothness."""
    steps = rng.normal(0.0, std, (n, 3))
    steps = (steps + np.roll(steps, 1, axis=0)) / 2
    out = np.zeros((n, 3))
    for k in range(1, n):
        out[k] = (1.0 - pull) * out[k - 1] + steps[k]
    return out


def _small_rotation(angles: np.ndarray) -> np.ndarray:
    """(3, 3) rotation for small rotation-vector ``angles`` (3,) (Rodrigues)."""
    theta = float(np.linalg.norm(angles))
    if theta < 1e-12:
        return np.eye(3)
    k = angles / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def _shake(rng: np.random.Generator, n: int, std: float, window: int) -> np.ndarray:
    raw = rng.normal(0.0, std, (n + window, 3))
    kernel = np.ones(window) / window
    return np.stack([np.convolve(raw[:, a], kernel, "valid")[:n] for a in range(3)], axis=1)


# Third-person cameras of the corpus: a much wider range of static poses than the evaluation camera.
CORPUS_FIXED_CAMERA = CameraConfig(
    azimuth_deg=(-45.0, 45.0),
    elevation_deg=(20.0, 60.0),
    distance_m=(0.9, 1.5),
    fovy_deg=(40.0, 70.0),
    roll_deg=(-4.0, 4.0),
    look_at_jitter_m=0.06,
)
HANDHELD_CAMERA = CameraConfig(
    azimuth_deg=(-35.0, 35.0),
    elevation_deg=(25.0, 50.0),
    distance_m=(0.85, 1.3),
    fovy_deg=(45.0, 65.0),
    roll_deg=(-6.0, 6.0),
    look_at_jitter_m=0.06,
)
EGOCENTRIC_CAMERA = CameraConfig(
    look_at=(0.45, 0.0, 0.05),
    azimuth_deg=(160.0, 200.0),  # from behind the hand (the person's side, -x)
    elevation_deg=(50.0, 68.0),
    distance_m=(0.6, 0.8),
    fovy_deg=(70.0, 90.0),
    roll_deg=(-4.0, 4.0),
    look_at_jitter_m=0.04,
)


class HandheldCameraRig(CameraRig):
    """A phone held by a person: smooth random walk of position and aim, with hand shake."""

    kind = "handheld"

    def __init__(self, config: CameraConfig | None = None, walk: WalkConfig | None = None) -> None:
        super().__init__(config or HANDHELD_CAMERA)
        self.walk = walk or WalkConfig()
        self._poses = np.repeat(look_at_pose(np.array([1.5, 0.0, 0.8]), np.zeros(3))[None], 1, axis=0)

    def sample(self, rng: np.random.Generator) -> None:
        eye, target, roll = self._sample_placement(rng)
        w = self.walk
        eyes = eye + _ou_walk(rng, w.frames, w.eye_std_m, w.pull)
        targets = target + _ou_walk(rng, w.frames, w.target_std_m, w.pull)
        shake = _shake(rng, w.frames, w.shake_std_rad, w.shake_smooth_frames)
        poses = np.empty((w.frames, 4, 4))
        for k in range(w.frames):
            T = look_at_pose(eyes[k], targets[k], roll)
            T[:3, :3] = T[:3, :3] @ _small_rotation(shake[k])
            poses[k] = T
        self._poses = poses

    def pose_at(self, frame: int) -> np.ndarray:
        return self._poses[min(int(frame), len(self._poses) - 1)].copy()


@dataclass(frozen=True)
class GazeConfig:
    """How the egocentric gaze follows a body: ``gain`` (0 = never, 1 = fully), ``lag`` (0..1, per frame)."""

    follow_body: str = "fr3/palm"
    gain: float = 0.45
    lag: float = 0.8
    walk: WalkConfig = field(
        default_factory=lambda: WalkConfig(eye_std_m=0.003, target_std_m=0.002, pull=0.05)
    )


class EgocentricCameraRig(CameraRig):
    """A head-mounted camera above and behind the hand; the gaze follows ``follow_body`` with lag."""

    kind = "egocentric"

    def __init__(self, config: CameraConfig | None = None, gaze: GazeConfig | None = None) -> None:
        super().__init__(config or EGOCENTRIC_CAMERA)
        self.gaze = gaze or GazeConfig()
        self._eyes = np.zeros((1, 3))
        self._targets = np.zeros((1, 3))
        self._roll = 0.0
        self._poses: dict[int, np.ndarray] = {}
        self._gaze_point: np.ndarray | None = None

    def sample(self, rng: np.random.Generator) -> None:
        eye, target, roll = self._sample_placement(rng)
        w = self.gaze.walk
        self._eyes = eye + _ou_walk(rng, w.frames, w.eye_std_m, w.pull)
        self._targets = target + _ou_walk(rng, w.frames, w.target_std_m, w.pull)
        self._roll = roll
        self._poses = {}
        self._gaze_point = None

    def _base_pose(self, frame: int, gaze_point: np.ndarray | None) -> np.ndarray:
        k = min(int(frame), len(self._eyes) - 1)
        target = self._targets[k]
        if gaze_point is not None:
            target = (1.0 - self.gaze.gain) * target + self.gaze.gain * gaze_point
        return look_at_pose(self._eyes[k], target, self._roll)

    def apply(self, model, data, frame: int) -> None:
        """Update the gaze from the followed body's position, store this frame's pose, move the camera."""
        import mujoco

        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.gaze.follow_body)
        if body >= 0 and self.gaze.gain > 0:
            p = np.asarray(data.xpos[body], float).copy()
            if self._gaze_point is None:
                self._gaze_point = p
            else:
                self._gaze_point = self.gaze.lag * self._gaze_point + (1.0 - self.gaze.lag) * p
        self._poses[int(frame)] = self._base_pose(frame, self._gaze_point)
        super().apply(model, data, frame)

    def pose_at(self, frame: int) -> np.ndarray:
        pose = self._poses.get(int(frame))
        return (pose if pose is not None else self._base_pose(frame, self._gaze_point)).copy()


CORPUS_CAMERA_RIGS: dict[str, type[CameraRig]] = {
    "handheld": HandheldCameraRig,
    "egocentric": EgocentricCameraRig,
}
