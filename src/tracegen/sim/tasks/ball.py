"""``ball``: put the (tennis) ball into the open box.

Starts grasped (the paper's comparison protocol). Success: the ball's centre is inside the box's inner
footprint and below the rim (so a ball resting on the rim fails), and it is released.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.geometry import yaw_quat
from tracegen.sim.env import GraspGroup
from tracegen.sim.tasks.base import SuccessResult, Task
from tracegen.sim.tasks.common import (
    add_free_body,
    add_static_box,
    in_region,
    pick,
    sample_separated,
)
from tracegen.sim.trajectory import JointTrajectory, Waypoint

BALL = "ball"
BOX = "box"


class BallTask(Task):
    """See the module docstring."""

    name = "ball"
    starts_grasped = True
    ball_radius = 0.033
    box_inner_half = (0.07, 0.085)
    wall_height = 0.075
    wall_thickness = 0.008
    start_xy_box = ((0.28, 0.38), (-0.15, 0.15))
    start_z = (0.22, 0.3)

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        box_xy = sample_separated(rng, 1, 0.0, x_range=(0.45, 0.62), y_range=(-0.22, 0.22))[0]
        return {
            "box_center": box_xy.tolist(),
            "box_inner_half": float(rng.uniform(*self.box_inner_half)),
            "box_yaw": float(rng.uniform(-0.4, 0.4)),
            "start_pos": [
                float(rng.uniform(*self.start_xy_box[0])),
                float(rng.uniform(*self.start_xy_box[1])),
                float(rng.uniform(*self.start_z)),
            ],
            "start_yaw": float(rng.uniform(-0.6, 0.6)),
        }

    def build(self, spec, layout: dict[str, Any]) -> list[GraspGroup]:
        half, t, h = layout["box_inner_half"], self.wall_thickness, self.wall_height
        box = spec.worldbody.add_body(
            name=BOX, pos=[*layout["box_center"], 0.0], quat=yaw_quat(layout["box_yaw"])
        )
        add_static_box(box, "box/floor", [0, 0, 0.002], [half + t, half + t, 0.002], "cardboard")
        for k, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
            size = [t / 2, half + t, h / 2] if sx else [half + t, t / 2, h / 2]
            add_static_box(
                box, f"box/wall{k}", [sx * (half + t / 2), sy * (half + t / 2), h / 2], size, "cardboard"
            )
        r = self.ball_radius
        add_free_body(
            spec, BALL, [0.3, 0.0, r], "sphere", [r, 0, 0], "tennis", 0.058, friction=(0.9, 0.02, 0.002)
        )
        return [GraspGroup("ball", (BALL,))]

    def reset(self, env) -> None:
        import mujoco

        layout = env.layout
        env.teleport_arm(env.ik(layout["start_pos"], layout["start_yaw"]), 0.0)
        env.set_free_body(BALL, env.tcp_pose()[:3, 3])
        mujoco.mj_forward(env.model, env.data)
        env.attach(BALL)

    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        ball = pick(rng, ["tennis ball", "ball", "yellow ball"])
        return (
            f"Put the {ball} into the box.",
            f"Carry the {ball} over the box, lower it inside, then open the gripper.",
            f"Can you drop the {ball} into the box for me?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        cx, cy = env.layout["box_center"]
        yaw = env.layout["start_yaw"]
        high = self.wall_height + self.ball_radius + 0.07
        low = self.wall_height + self.ball_radius + 0.015
        return env.plan(
            [
                Waypoint((cx, cy, high), yaw, 0.0, 1.4, "move"),
                Waypoint((cx, cy, low), yaw, 0.0, 0.6, "lower"),
                Waypoint((cx, cy, low), yaw, 1.0, 0.4, "release"),
                Waypoint((cx, cy, high + 0.05), yaw, 1.0, 0.8, "retreat"),
            ]
        )

    def success(self, env) -> SuccessResult:
        T_world_box = env.body_pose(BOX)
        pos = env.body_pos(BALL)
        local = T_world_box[:3, :3].T @ (pos - T_world_box[:3, 3])
        half = env.layout["box_inner_half"]
        inside = in_region(local, (0.0, 0.0), (half, half))
        below_rim = local[2] < self.wall_height
        released = not env.is_attached(BALL)
        ok = inside and bool(below_rim) and released
        detail = {
            "ball_in_box_frame": local.tolist(),
            "inside": inside,
            "below_rim": bool(below_rim),
            "released": released,
        }
        return SuccessResult(ok, (ok,), detail)
