"""Typed, frozen configs of the simulation suite, with named presets (``tiny``, ``default``, ``paper``).

Everything numeric that shapes an episode lives here: image size and frame rate, physics step,
camera placement ranges, lighting and colour ranges. Task-specific layout ranges live with each task.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from tracegen.config import resolve
from tracegen.errors import ConfigError


@dataclass(frozen=True)
class RenderConfig:
    """Offscreen rendering.

    width, height: image size in pixels.  shadows / reflections / msaa: off for speed (dependencies.md §4).
    depth_unit_m: quantisation of the depth PNGs written to disk (data-format.md §2).
    znear_m, zfar_m: clip planes of the rendered depth; farther pixels read as 0 (no measurement).
    """

    width: int = 256
    height: int = 256
    shadows: bool = False
    reflections: bool = False
    msaa: bool = False
    depth_unit_m: float = 0.001
    znear_m: float = 0.02
    zfar_m: float = 6.0

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"render: image size must be >= 8x8, got {self.width}x{self.height}")


@dataclass(frozen=True)
class CameraConfig:
    """Placement ranges of the fixed third-person RGB-D camera (world frame; table top at z = 0).

    The camera sits on the far side of the table facing the robot, like the paper's set-up: its
    position is ``look_at + distance * (cos(el) cos(az), cos(el) sin(az), sin(el))`` with azimuth,
    elevation, distance and the look-at point drawn uniformly within the ranges below.
    """

    look_at: tuple[float, float, float] = (0.38, 0.0, 0.12)
    look_at_jitter_m: float = 0.03
    azimuth_deg: tuple[float, float] = (-12.0, 12.0)
    elevation_deg: tuple[float, float] = (30.0, 40.0)
    distance_m: tuple[float, float] = (1.15, 1.3)
    fovy_deg: tuple[float, float] = (48.0, 54.0)
    roll_deg: tuple[float, float] = (-2.0, 2.0)


@dataclass(frozen=True)
class AppearanceConfig:
    """Lighting and colour randomisation ranges (RGB in [0, 1])."""

    table_rgb_low: tuple[float, float, float] = (0.42, 0.36, 0.3)
    table_rgb_high: tuple[float, float, float] = (0.82, 0.8, 0.76)
    floor_rgb_low: tuple[float, float, float] = (0.15, 0.15, 0.15)
    floor_rgb_high: tuple[float, float, float] = (0.45, 0.45, 0.5)
    backdrop_rgb_low: tuple[float, float, float] = (0.55, 0.58, 0.6)
    backdrop_rgb_high: tuple[float, float, float] = (0.88, 0.86, 0.82)
    light_diffuse: tuple[float, float] = (0.5, 0.85)
    light_offset_m: float = 0.5


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics: time step, frame rate (frames per second of the recorded video), solver."""

    timestep_s: float = 0.002
    fps: float = 10.0
    integrator: str = "implicitfast"
    max_frames: int = 400

    @property
    def substeps(self) -> int:
        n = round(1.0 / (self.fps * self.timestep_s))
        if n < 1:
            raise ConfigError(f"physics: fps {self.fps} is faster than the time step {self.timestep_s}")
        return n


@dataclass(frozen=True)
class SimConfig:
    """The whole simulation suite config (one preset per use: ``tiny`` for tests, ``default``, ``paper``)."""

    render: RenderConfig = field(default_factory=RenderConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    robot: str = "fr3"
    robot_path: str = ""
    randomize_appearance: bool = True


def _tiny() -> SimConfig:
    return replace(SimConfig(), render=RenderConfig(width=64, height=64))


def _default() -> SimConfig:
    return SimConfig()


def _paper() -> SimConfig:
    # SigLIP-B/16-384 sees 384x384 inputs in the paper; a faithful, still cheap resolution.
    return replace(SimConfig(), render=RenderConfig(width=384, height=384))


SIM_PRESETS: dict[str, Callable[[], SimConfig]] = {"tiny": _tiny, "default": _default, "paper": _paper}


def resolve_config(name_or_path: str = "default", overrides: tuple[str, ...] | list[str] = ()) -> SimConfig:
    """A preset by name or a YAML path, then ``key=value`` overrides (e.g. ``render.width=128``)."""
    return resolve(SimConfig, SIM_PRESETS, name_or_path, list(overrides))


sim_config = resolve_config
"""The older name of :func:`resolve_config` (every part's preset resolver has that one name)."""
