"""``block``: place the block on the purple region (two distractor regions of other colours).

Starts grasped (the paper's comparison protocol): the block is in the gripper above the table.
Success: the block's centre lies over the purple region, it rests on the table and is released.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.sim.env import GraspGroup
from tracegen.sim.tasks.base import SuccessResult, Task
from tracegen.sim.tasks.common import add_free_body, add_region, in_region, pick, sample_separated
from tracegen.sim.trajectory import JointTrajectory, Waypoint

BLOCK = "block"
TARGET_COLOR = "purple"
DISTRACTOR_COLORS = ("red", "green", "blue", "yellow", "orange")
BLOCK_COLORS = ("blue", "yellow", "orange", "cyan", "red")


class BlockTask(Task):
    """See the module docstring. Layout ranges are class attributes."""

    name = "block"
    starts_grasped = True
    block_half = 0.022
    region_half = (0.055, 0.075)
    num_distractors = 2
    start_xy_box = ((0.28, 0.38), (-0.12, 0.12))
    start_z = (0.2, 0.28)
    release_clearance = 0.01
    rest_tolerance = 0.012

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        centers = sample_separated(rng, 1 + self.num_distractors, 0.17)
        colors = rng.choice(DISTRACTOR_COLORS, self.num_distractors, replace=False).tolist()
        half = float(rng.uniform(*self.region_half))
        block_color = pick(rng, [c for c in BLOCK_COLORS if c not in colors])
        return {
            "regions": [
                {"color": c, "center": centers[i].tolist(), "half": [half, half]}
                for i, c in enumerate([TARGET_COLOR, *colors])
            ],
            "block_color": block_color,
            "start_pos": [
                float(rng.uniform(*self.start_xy_box[0])),
                float(rng.uniform(*self.start_xy_box[1])),
                float(rng.uniform(*self.start_z)),
            ],
            "start_yaw": float(rng.uniform(-0.6, 0.6)),
        }

    def build(self, spec, layout: dict[str, Any]) -> list[GraspGroup]:
        for i, region in enumerate(layout["regions"]):
            add_region(
                spec, f"region{i}_{region['color']}", region["center"], region["half"], region["color"]
            )
        h = self.block_half
        add_free_body(spec, BLOCK, [0.5, 0.0, h], "box", [h, h, h], layout["block_color"], 0.05)
        return [GraspGroup("block", (BLOCK,))]

    def reset(self, env) -> None:
        layout = env.layout
        q = env.ik(layout["start_pos"], layout["start_yaw"])
        env.teleport_arm(q, 0.0)
        T = env.tcp_pose()
        quat = np.zeros(4)
        import mujoco

        mujoco.mju_mat2Quat(quat, (T[:3, :3] @ np.diag([1.0, -1.0, -1.0])).ravel())
        env.set_free_body(BLOCK, T[:3, 3], quat)
        mujoco.mj_forward(env.model, env.data)
        env.attach(BLOCK)

    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        block = f"{layout['block_color']} block"
        region = pick(rng, ["region", "paper", "square"])
        return (
            f"Place the {block} on the purple {region}.",
            f"Move the {block} above the purple {region}, lower it onto it, then release it.",
            f"Could you put the {block} on the purple {region}, please?",
        )

    def target(self, layout: dict[str, Any]) -> dict[str, Any]:
        return layout["regions"][0]

    def expert(self, env, subtask: int) -> JointTrajectory:
        region = self.target(env.layout)
        cx, cy = region["center"]
        yaw = env.layout["start_yaw"]
        release_z = 2 * self.block_half + self.release_clearance - self.block_half
        return env.plan(
            [
                Waypoint((cx, cy, 0.14), yaw, 0.0, 1.4, "move"),
                Waypoint((cx, cy, release_z), yaw, 0.0, 0.8, "lower"),
                Waypoint((cx, cy, release_z), yaw, 1.0, 0.4, "release"),
                Waypoint((cx, cy, 0.2), yaw, 1.0, 0.8, "retreat"),
            ]
        )

    def success(self, env) -> SuccessResult:
        region = self.target(env.layout)
        pos = env.body_pos(BLOCK)
        inside = in_region(pos, region["center"], region["half"])
        resting = pos[2] < self.block_half + self.rest_tolerance
        released = not env.is_attached(BLOCK)
        ok = inside and resting and released
        detail = {"block_pos": pos.tolist(), "inside": inside, "resting": bool(resting), "released": released}
        return SuccessResult(ok, (ok,), detail)
