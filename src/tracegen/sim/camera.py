"""Camera rigs: where the RGB-D camera is in every frame, with known intrinsics.

A rig adds one MuJoCo camera, carried by a mocap body, to the scene. :meth:`CameraRig.sample` draws the
episode's randomised placement; :meth:`CameraRig.pose_at` gives ``T_world_cam`` (OpenCV axes: x right,
y down, z forward) for a frame. :class:`FixedCameraRig` keeps one pose; a hand-held or egocentric rig
subclasses :class:`CameraRig` and returns a different pose per frame (see :class:`OrbitingCameraRig`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from tracegen import geometry
from tracegen.sim.config import CameraConfig

CAMERA_NAME = "rig/cam"
CAMERA_BODY = "rig/mount"
# MuJoCo cameras look along -z with y up; OpenCV cameras look along +z with y down.
CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])


def look_at_pose(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) ``T_world_cam`` (OpenCV axes) of a camera at ``eye`` looking at ``target``, world z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    R = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return geometry.make_transform(R, eye)


class CameraRig(ABC):
    """One RGB-D camera on a mocap mount. Subclasses decide the pose per frame."""

    kind: str = "fixed"

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config or CameraConfig()
        self.fovy_rad = float(np.deg2rad(np.mean(self.config.fovy_deg)))

    def add_to_spec(self, spec) -> None:
        """Add the mocap mount and its camera (named :data:`CAMERA_NAME`) to ``spec``."""
        mount = spec.worldbody.add_body(name=CAMERA_BODY, mocap=True, pos=[2.0, 0.0, 1.0])
        mount.add_camera(name=CAMERA_NAME, fovy=float(np.rad2deg(self.fovy_rad)))

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> None:
        """Draw this episode's placement (and intrinsics) from the config ranges."""

    @abstractmethod
    def pose_at(self, frame: int) -> np.ndarray:
        """(4, 4) ``T_world_cam`` (OpenCV axes) at video frame ``frame``."""

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """(3, 3) K in pixels for a ``width`` x ``height`` image (square pixels, centred principal point)."""
        return geometry.intrinsics_from_fov(width, height, self.fovy_rad)

    def apply(self, model, data, frame: int) -> None:
        """Move the MuJoCo camera to this rig's pose at ``frame`` and set its field of view."""
        import mujoco

        T = self.pose_at(frame)
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CAMERA_BODY)
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        mocap = model.body_mocapid[body]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (T[:3, :3] @ CV_FROM_MJ).ravel())
        data.mocap_pos[mocap] = T[:3, 3]
        data.mocap_quat[mocap] = quat
        model.cam_fovy[cam] = np.rad2deg(self.fovy_rad)

    def _sample_placement(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        c = self.config
        az = np.deg2rad(rng.uniform(*c.azimuth_deg))
        el = np.deg2rad(rng.uniform(*c.elevation_deg))
        dist = rng.uniform(*c.distance_m)
        target = np.asarray(c.look_at, float) + rng.uniform(-c.look_at_jitter_m, c.look_at_jitter_m, 3)
        # The camera faces the robot from the far side of the table (+x), like the paper's set-up.
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self.fovy_rad = float(np.deg2rad(rng.uniform(*c.fovy_deg)))
        return eye, target, float(np.deg2rad(rng.uniform(*c.roll_deg)))


class FixedCameraRig(CameraRig):
    """A static third-person camera, randomised per episode (pose jitter, field of view)."""

    kind = "fixed"

    def __init__(self, config: CameraConfig | None = None) -> None:
        super().__init__(config)
        self._pose = look_at_pose(np.array([1.5, 0.0, 0.8]), np.asarray(self.config.look_at, float))

    def sample(self, rng: np.random.Generator) -> None:
        eye, target, roll = self._sample_placement(rng)
        self._pose = look_at_pose(eye, target, roll)

    def pose_at(self, frame: int) -> np.ndarray:
        return self._pose.copy()


class OrbitingCameraRig(CameraRig):
    """A slowly moving camera (a stand-in for a hand-held phone): orbits and bobs around the look-at point.

    orbit_deg_per_frame: azimuth change per frame; bob_m: vertical sway amplitude; bob_period_frames.
    """

    kind = "handheld"

    def __init__(
        self,
        config: CameraConfig | None = None,
        orbit_deg_per_frame: float = 0.4,
        bob_m: float = 0.03,
        bob_period_frames: float = 40.0,
    ) -> None:
        super().__init__(config)
        self.orbit = np.deg2rad(orbit_deg_per_frame)
        self.bob_m = bob_m
        self.bob_period = bob_period_frames
        self._eye = np.array([1.5, 0.0, 0.8])
        self._target = np.asarray(self.config.look_at, float)
        self._roll = 0.0
        self._direction = 1.0

    def sample(self, rng: np.random.Generator) -> None:
        self._eye, self._target, self._roll = self._sample_placement(rng)
        self._direction = float(rng.choice([-1.0, 1.0]))

    def pose_at(self, frame: int) -> np.ndarray:
        rel = self._eye - self._target
        a = self._direction * self.orbit * frame
        c, s = np.cos(a), np.sin(a)
        rel = np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]])
        rel[2] += self.bob_m * np.sin(2 * np.pi * frame / self.bob_period)
        return look_at_pose(self._target + rel, self._target, self._roll)


CAMERA_RIGS: dict[str, type[CameraRig]] = {"fixed": FixedCameraRig, "handheld": OrbitingCameraRig}
