"""Typed, frozen configs of trace execution (depth rescaling -> end-effector path -> timing -> IK).

Every number that shapes how a trace becomes robot motion lives here, grouped per stage, with the
named presets ``default`` (what ``tracegen execute`` and the TraceGen policy use) and ``tiny`` (fewer
IK iterations, for tests). Units: metres, radians, seconds, pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from tracegen.config import resolve
from tracegen.errors import ConfigError
from tracegen.robots.ik import IKConfig


@dataclass(frozen=True)
class DepthRescaleConfig:
    """Depth rescaling of predicted traces to the sensor depth (paper appendix "Depth rescaling").

    method: ``gaussian`` (the paper's pixel-wise sensor/reference ratio map, smoothed by a Gaussian),
        ``median`` (one global median ratio, as NovaFlow) or ``none``.
    sigma_fraction: Gaussian standard deviation as a fraction of max(W, H) (the authors' code uses
        30 px on ~640 px images, about 0.047).
    ratio_min / ratio_max: the ratio map is clipped to this range before and after blurring.
    sample_at: ``step`` multiplies each point's z by the ratio at its pixel at that step, ``query``
        uses the ratio at its query pixel for the whole track.
    min_depth_m: reference or sensor depths at or below this count as holes.
    """

    method: Literal["gaussian", "median", "none"] = "gaussian"
    sigma_fraction: float = 0.047
    ratio_min: float = 0.5
    ratio_max: float = 2.0
    sample_at: Literal["step", "query"] = "step"
    min_depth_m: float = 1e-3

    def __post_init__(self) -> None:
        if self.sigma_fraction <= 0:
            raise ConfigError(f"depth_rescale.sigma_fraction: expected > 0, got {self.sigma_fraction}")
        if not 0 < self.ratio_min <= 1 <= self.ratio_max:
            raise ConfigError(
                f"depth_rescale: need 0 < ratio_min <= 1 <= ratio_max, got {self.ratio_min}, {self.ratio_max}"
            )


@dataclass(frozen=True)
class SelectionConfig:
    """Which trace points belong to the end-effector.

    With the robot state known (``gripper`` mode) a point is selected when its query pixel lies within
    ``gripper_radius_m`` (converted to pixels at the gripper's depth) of the projected gripper and its
    query depth within ``depth_tolerance_m`` of the gripper's; the radius grows by ``radius_growth``
    up to ``max_radius_m`` until ``min_points`` are found. Otherwise (or when that fails) the dominant
    moving cluster is used: points whose track leaves a ``moving_threshold_m`` ball, grouped when their
    displacement tracks agree within ``cluster_tolerance_m`` (RMS over steps).
    gripper_offsets_m: points along the TCP z axis (0 = TCP, negative = towards the hand) that are
        projected as gripper centres, so the fingers and the hand count, not only the TCP.
    use_ee_track: follow the trace's own end-effector track (``meta.extra["ee_uvz"]``: logged, or
        predicted by a model with ``fusion.ee_track``) instead of selecting points, when it has one.
    """

    gripper_radius_m: float = 0.05
    max_radius_m: float = 0.12
    radius_growth: float = 1.4
    depth_tolerance_m: float = 0.08
    min_points: int = 3
    gripper_offsets_m: tuple[float, ...] = (0.0, -0.04, -0.09)
    moving_threshold_m: float = 0.02
    cluster_tolerance_m: float = 0.03
    min_cluster_points: int = 2
    use_ee_track: bool = True

    def __post_init__(self) -> None:
        if self.gripper_radius_m <= 0 or self.max_radius_m < self.gripper_radius_m or self.radius_growth <= 1:
            raise ConfigError("selection: need 0 < gripper_radius_m <= max_radius_m and radius_growth > 1")
        if self.min_points < 1 or self.min_cluster_points < 1:
            raise ConfigError("selection: min_points and min_cluster_points must be >= 1")


@dataclass(frozen=True)
class PathConfig:
    """Aggregation of the selected points into one end-effector path in the robot base frame.

    orientation: ``fixed`` (default) keeps the start orientation and follows the robust median
        displacement; ``kabsch`` applies the rotation of the best rigid fit of the selected points. It
        needs at least ``min_kabsch_points`` points spread over ``min_kabsch_spread_m`` that move
        rigidly (median RMS fit residual at most ``max_rigid_residual_m``: a cloth does not);
        otherwise that path keeps its orientation, with a note saying why.
    inlier_threshold_m: residuals above this (and above ``inlier_mad_factor`` robust sigmas) are
        dropped from the rigid fit, iterated ``robust_iterations`` times.
    max_rotation_rad: rotations of larger total angle are scaled down to it (a safety cap).
    smooth_window: odd number of steps of the centred moving average applied to positions (1 = off).
    """

    orientation: Literal["kabsch", "fixed"] = "fixed"
    min_kabsch_points: int = 4
    min_kabsch_spread_m: float = 0.02
    max_rigid_residual_m: float = 0.01
    inlier_threshold_m: float = 0.02
    inlier_mad_factor: float = 3.0
    robust_iterations: int = 3
    max_rotation_rad: float = 1.2
    smooth_window: int = 3

    def __post_init__(self) -> None:
        if self.smooth_window < 1 or self.smooth_window % 2 == 0:
            raise ConfigError(f"path.smooth_window: expected an odd number >= 1, got {self.smooth_window}")
        if self.min_kabsch_points < 3:
            raise ConfigError(
                f"path.min_kabsch_points: a rigid fit needs >= 3 points, got {self.min_kabsch_points}"
            )


@dataclass(frozen=True)
class TimingConfig:
    """Time parameterisation: trapezoidal speed profile along the path under Cartesian limits, then a
    uniform slow-down until the joint trajectory respects the joint limits.

    max_speed_m_s / max_accel_m_s2: TCP linear limits.  max_angular_speed_rad_s / max_angular_accel_rad_s2:
    TCP rotation limits.  control_dt_s: sample period of the output joint trajectory.
    joint_speed_limits / joint_accel_limits: per-joint limits (rad/s, rad/s²; FR3 datasheet values)
    scaled by ``joint_limit_fraction``.  settle_s: hold at the end so the controller can converge.
    """

    max_speed_m_s: float = 0.25
    max_accel_m_s2: float = 0.6
    max_angular_speed_rad_s: float = 1.0
    max_angular_accel_rad_s2: float = 2.5
    control_dt_s: float = 0.05
    joint_speed_limits: tuple[float, ...] = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
    joint_accel_limits: tuple[float, ...] = (10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0)
    joint_limit_fraction: float = 0.5
    settle_s: float = 0.3

    def __post_init__(self) -> None:
        positive = (
            self.max_speed_m_s,
            self.max_accel_m_s2,
            self.max_angular_speed_rad_s,
            self.max_angular_accel_rad_s2,
            self.control_dt_s,
        )
        if min(positive) <= 0:
            raise ConfigError("timing: speed, acceleration limits and control_dt_s must be > 0")
        if not 0 < self.joint_limit_fraction <= 1:
            raise ConfigError(
                f"timing.joint_limit_fraction: expected (0, 1], got {self.joint_limit_fraction}"
            )
        if len(self.joint_speed_limits) != len(self.joint_accel_limits):
            raise ConfigError("timing: joint_speed_limits and joint_accel_limits must have the same length")


@dataclass(frozen=True)
class GripperConfig:
    """Gripper open/close events (explicit events in the trajectory file), read from the path's shape.

    mode:
      ``place`` (default): a gripper that starts closed releases at the path's last low point (the
        bottom of the last dip that is followed by a rise of at least ``rise_m``, once the path has left
        its start's height band of ``rise_m``: a held edge is not let go where it lies); the trace's own
        retreat after it is cut and replaced by a vertical lift of ``release_lift_m``. No such point:
        release at the end. A gripper that starts open first closes at the first low point, then
        places the same way.
      ``keep``: never change the opening (tools held throughout, e.g. a brush).
      ``release-at-end``: keep the whole path, open at its end, lift.
    open_opening / closed_opening: opening commands in [0, 1] (1 = fully open).
    hold_s: pause before and after a gripper event so the fingers settle.
    """

    mode: Literal["place", "keep", "release-at-end"] = "place"
    open_opening: float = 1.0
    closed_opening: float = 0.0
    rise_m: float = 0.03
    release_lift_m: float = 0.08
    hold_s: float = 0.3

    def __post_init__(self) -> None:
        if not (0 <= self.closed_opening <= 1 and 0 <= self.open_opening <= 1):
            raise ConfigError("gripper: openings must lie in [0, 1]")
        if self.rise_m <= 0 or self.release_lift_m < 0 or self.hold_s < 0:
            raise ConfigError("gripper: rise_m must be > 0; release_lift_m and hold_s >= 0")


@dataclass(frozen=True)
class ControlConfig:
    """The whole trace -> joint trajectory pipeline."""

    depth_rescale: DepthRescaleConfig = field(default_factory=DepthRescaleConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    path: PathConfig = field(default_factory=PathConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)


def _default() -> ControlConfig:
    return ControlConfig()


def _tiny() -> ControlConfig:
    return replace(ControlConfig(), ik=replace(IKConfig(), max_iters=30))


CONTROL_PRESETS: dict[str, Callable[[], ControlConfig]] = {"default": _default, "tiny": _tiny}


def resolve_config(name_or_path: str | Path = "default", overrides: Sequence[str] = ()) -> ControlConfig:
    """A preset by name (``default``, ``tiny``) or a YAML path, then ``key=value`` overrides."""
    return resolve(ControlConfig, CONTROL_PRESETS, name_or_path, list(overrides))


control_config = resolve_config
"""The older name of :func:`resolve_config` (every part's preset resolver has that one name)."""
