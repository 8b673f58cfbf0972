"""The table-top scene: floor, backdrop, table, lights, the robot and the camera rig, as an ``MjSpec``.

World frame: table top at z = 0, robot base at the origin facing +x, camera on the far (+x) side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.robots.base import RobotBuilder, RobotSpec
from tracegen.sim.camera import CameraRig
from tracegen.sim.config import SimConfig

TABLE_X = (-0.3, 1.05)
TABLE_Y = (-0.65, 0.65)
TABLE_THICKNESS = 0.04
FLOOR_Z = -0.75
ROBOT_PREFIX = "fr3/"


@dataclass(frozen=True)
class SceneAppearance:
    """One episode's drawn colours and light (RGB in [0, 1])."""

    table_rgb: tuple[float, float, float]
    floor_rgb: tuple[float, float, float]
    backdrop_rgb: tuple[float, float, float]
    light_diffuse: float
    light_pos: tuple[float, float, float]

    @classmethod
    def sample(cls, config: SimConfig, rng: np.random.Generator) -> SceneAppearance:
        """Colours on each surface's low-high line (one blend factor per surface: no random hues)."""
        a = config.appearance
        ranges = (
            (a.table_rgb_low, a.table_rgb_high),
            (a.floor_rgb_low, a.floor_rgb_high),
            (a.backdrop_rgb_low, a.backdrop_rgb_high),
        )
        if not config.randomize_appearance:
            blend, diffuse, offset = np.full(3, 0.5), float(np.mean(a.light_diffuse)), np.zeros(2)
        else:
            offset = rng.uniform(-a.light_offset_m, a.light_offset_m, 2)
            blend = rng.uniform(0.0, 1.0, 3)
            diffuse = float(rng.uniform(*a.light_diffuse))
        table, floor, backdrop = (
            tuple(float(x) for x in np.asarray(lo) + t * (np.asarray(hi) - np.asarray(lo)))
            for (lo, hi), t in zip(ranges, blend, strict=True)
        )
        return cls(table, floor, backdrop, diffuse, (0.4 + float(offset[0]), float(offset[1]), 1.6))


def new_spec(config: SimConfig):
    """An empty ``MjSpec`` with the suite's solver, units and visual settings."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "tracegen_sim"
    spec.compiler.degree = False
    spec.option.timestep = config.physics.timestep_s
    spec.option.integrator = {
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
    }[config.physics.integrator]
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    r = config.render
    spec.stat.extent = 1.0
    spec.visual.map.znear = r.znear_m
    spec.visual.map.zfar = r.zfar_m
    spec.visual.quality.offsamples = 4 if r.msaa else 0
    spec.visual.global_.offwidth = max(r.width, 640)
    spec.visual.global_.offheight = max(r.height, 480)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    return spec


def build_scene(
    config: SimConfig, appearance: SceneAppearance, robot_builder: RobotBuilder, camera: CameraRig
) -> tuple[object, RobotSpec]:
    """Spec with floor, backdrop, table, light, robot (prefix ``fr3/``) and camera; tasks add objects."""
    import mujoco

    spec = new_spec(config)
    geom_t = mujoco.mjtGeom
    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=geom_t.mjGEOM_PLANE,
        size=[4, 4, 0.1],
        pos=[0, 0, FLOOR_Z],
        rgba=[*appearance.floor_rgb, 1.0],
    )
    world.add_geom(
        name="backdrop",
        type=geom_t.mjGEOM_BOX,
        size=[0.02, 4.0, 2.0],
        pos=[-1.6, 0, FLOOR_Z + 2.0],
        rgba=[*appearance.backdrop_rgb, 1.0],
        contype=0,
        conaffinity=0,
    )
    cx, cy = np.mean(TABLE_X), np.mean(TABLE_Y)
    hx, hy = np.ptp(TABLE_X) / 2, np.ptp(TABLE_Y) / 2
    world.add_geom(
        name="table",
        type=geom_t.mjGEOM_BOX,
        size=[hx, hy, TABLE_THICKNESS / 2],
        pos=[cx, cy, -TABLE_THICKNESS / 2],
        rgba=[*appearance.table_rgb, 1.0],
        friction=[0.6, 0.005, 0.0001],
    )
    for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        world.add_geom(
            name=f"table_leg{k}",
            type=geom_t.mjGEOM_BOX,
            size=[0.03, 0.03, -FLOOR_Z / 2],
            pos=[cx + sx * (hx - 0.05), cy + sy * (hy - 0.05), FLOOR_Z / 2 - TABLE_THICKNESS / 2],
            rgba=[0.3, 0.3, 0.3, 1.0],
            contype=0,
            conaffinity=0,
        )
    d = appearance.light_diffuse
    world.add_light(
        name="key_light", pos=list(appearance.light_pos), dir=[0, 0, -1], diffuse=[d, d, d], castshadow=False
    )
    robot = robot_builder.build(spec, ROBOT_PREFIX, (0.0, 0.0, 0.0), 0.0)
    camera.add_to_spec(spec)
    return spec, robot
