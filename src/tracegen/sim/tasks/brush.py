"""``brush``: sweep the trash into the dustpan with a brush held in the gripper.

Starts with the brush in the gripper, raised above the table (so the policy must lower it, like the
paper's test set-up). The dustpan floor is flush with the table (a visual plate) inside three walls;
its open side faces the trash. Success: the trash's centre lies on the dustpan floor, within the walls.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.geometry import yaw_quat
from tracegen.sim.colors import rgba
from tracegen.sim.env import GraspGroup
from tracegen.sim.tasks.base import SuccessResult, Task
from tracegen.sim.tasks.common import add_free_body, add_static_box, in_region, pick
from tracegen.sim.trajectory import JointTrajectory, Waypoint

BRUSH = "brush"
TRASH = "trash"
DUSTPAN = "dustpan"


class BrushTask(Task):
    """See the module docstring. Brush body frame: origin at the grip, handle along -z, head along y."""

    name = "brush"
    starts_grasped = True
    handle_length = 0.16
    handle_radius = 0.011
    head_half = (0.016, 0.065, 0.016)
    trash_half = 0.017
    pan_half = (0.07, 0.095)  # along the sweep, across it
    pan_wall_height = 0.03
    gap_range = (0.07, 0.11)
    sweep_clearance = 0.004

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        direction = float(rng.choice([-1.0, 1.0]))
        gap = float(rng.uniform(*self.gap_range))
        x = float(rng.uniform(0.42, 0.56))
        trash_y = float(rng.uniform(-0.12, -0.04)) * direction
        pan_center_y = trash_y + direction * (self.trash_half + gap + self.pan_half[0])
        return {
            "direction": [0.0, direction],
            "trash_pos": [x + float(rng.uniform(-0.02, 0.02)), trash_y],
            "pan_center": [x, pan_center_y],
            "start_pos": [
                float(rng.uniform(0.33, 0.42)),
                trash_y - direction * 0.05,
                float(rng.uniform(0.3, 0.34)),
            ],
        }

    @property
    def grip_height(self) -> float:
        """TCP height above the table when the brush head just clears it."""
        return self.sweep_clearance + 2 * self.head_half[2] + self.handle_length

    def build(self, spec, layout: dict[str, Any]) -> list[GraspGroup]:
        import mujoco

        d = np.asarray(layout["direction"])
        yaw = float(np.arctan2(d[1], d[0]))
        pan = spec.worldbody.add_body(name=DUSTPAN, pos=[*layout["pan_center"], 0.0], quat=yaw_quat(yaw))
        hx, hy, wall, t = *self.pan_half, self.pan_wall_height, 0.006
        pan.add_geom(
            name="dustpan/floor",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[hx, hy, 0.0006],
            pos=[0, 0, 0.0006],
            rgba=rgba("navy"),
            contype=0,
            conaffinity=0,
        )
        add_static_box(pan, "dustpan/back", [hx + t / 2, 0, wall / 2], [t / 2, hy + t, wall / 2], "navy")
        for k, s in enumerate((1, -1)):
            add_static_box(
                pan, f"dustpan/side{k}", [0, s * (hy + t / 2), wall / 2], [hx, t / 2, wall / 2], "navy"
            )
        brush = spec.worldbody.add_body(name=BRUSH, pos=[0.3, 0.3, 0.3])
        brush.add_freejoint(name="brush/free")
        L, r = self.handle_length, self.handle_radius
        brush.add_geom(
            name="brush/handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[r, 0, 0],
            fromto=[0, 0, 0.03, 0, 0, -L],
            rgba=rgba("orange"),
            mass=0.05,
        )
        hh = self.head_half
        brush.add_geom(
            name="brush/head",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(hh),
            pos=[0, 0, -L - hh[2]],
            rgba=rgba("charcoal"),
            mass=0.05,
            friction=[0.3, 0.005, 0.0001],
        )
        h = self.trash_half
        add_free_body(
            spec,
            TRASH,
            [*layout["trash_pos"], h],
            "box",
            [h, h, h],
            "yellow",
            0.02,
            friction=(0.35, 0.005, 0.0001),
        )
        return [GraspGroup("brush", (BRUSH,))]

    def _yaw(self, layout) -> float:
        d = layout["direction"]
        return float(np.arctan2(d[1], d[0]))

    def reset(self, env) -> None:
        import mujoco

        yaw = self._yaw(env.layout)
        env.teleport_arm(env.ik(env.layout["start_pos"], yaw), 0.0)
        env.set_free_body(BRUSH, env.tcp_pose()[:3, 3], np.asarray(yaw_quat(yaw)))
        mujoco.mj_forward(env.model, env.data)
        env.attach(BRUSH)

    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        trash = pick(rng, ["yellow trash", "trash", "yellow scrap"])
        return (
            f"Sweep the {trash} into the dustpan.",
            f"Lower the brush behind the {trash}, then push it along the table into the dustpan.",
            f"Could you brush the {trash} into the dustpan, please?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        layout = env.layout
        d = np.array([*layout["direction"], 0.0])
        yaw = self._yaw(layout)
        trash = np.array([*layout["trash_pos"], 0.0])
        behind = trash - d * (self.head_half[0] + self.trash_half + 0.025)
        end = np.array([*layout["pan_center"], 0.0]) - d * (self.head_half[0] + 2 * self.trash_half)
        z_low, z_high = self.grip_height, self.grip_height + 0.08
        return env.plan(
            [
                Waypoint((behind[0], behind[1], z_high), yaw, 0.0, 1.2, "reach"),
                Waypoint((behind[0], behind[1], z_low), yaw, 0.0, 0.8, "lower"),
                Waypoint((end[0], end[1], z_low), yaw, 0.0, 2.2, "sweep"),
                Waypoint((end[0], end[1], z_high), yaw, 0.0, 0.8, "lift"),
            ]
        )

    def success(self, env) -> SuccessResult:
        T_world_pan = env.body_pose(DUSTPAN)
        pos = env.body_pos(TRASH)
        local = T_world_pan[:3, :3].T @ (pos - T_world_pan[:3, 3])
        inside = in_region(local, (0.0, 0.0), self.pan_half)
        on_floor = local[2] < self.pan_wall_height
        ok = inside and bool(on_floor)
        return SuccessResult(ok, (ok,), {"trash_in_pan_frame": local.tolist(), "inside": inside})
