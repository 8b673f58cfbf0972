"""``sorting``: the appendix's long-horizon task: blocks to the green paper, trash to the red paper.

Four consecutive subtasks (paper, appendix "Long horizon experiments"): left trash -> red, pink block ->
green, blue block -> green, right trash -> red ("left"/"right" as seen in the camera image, i.e. world
-y / +y). Before each placing step a scripted grasp (the appendix's) moves to a preset pose above the
object, grasps it and lifts it to a fixed carry pose; the policy then only places. Success: all four
objects rest, released, inside their papers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.sim.env import GraspGroup
from tracegen.sim.tasks.base import SuccessResult, Task
from tracegen.sim.tasks.common import add_free_body, add_region, in_region
from tracegen.sim.trajectory import JointTrajectory, Waypoint

OBJECTS = ("left_trash", "pink_block", "blue_block", "right_trash")
TARGETS = {"left_trash": "red", "pink_block": "green", "blue_block": "green", "right_trash": "red"}
COLORS_OF = {"left_trash": "white", "pink_block": "pink", "blue_block": "blue", "right_trash": "white"}
PHRASES = {
    "left_trash": "left trash",
    "pink_block": "pink LEGO block",
    "blue_block": "blue LEGO block",
    "right_trash": "right trash",
}


class SortingTask(Task):
    """See the module docstring."""

    name = "sorting"
    starts_grasped = False
    subtask_names = OBJECTS
    expert_max_calls = 4
    block_half = 0.02
    trash_half = (0.022, 0.018, 0.016)
    region_half = (0.08, 0.11)
    carry_pos = (0.36, 0.0, 0.28)
    rest_tolerance = 0.012

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        red_side = float(rng.choice([-1.0, 1.0]))
        x_regions = float(rng.uniform(0.56, 0.62))
        regions = {
            "red": [x_regions, red_side * float(rng.uniform(0.13, 0.17))],
            "green": [x_regions, -red_side * float(rng.uniform(0.13, 0.17))],
        }
        ys = np.sort(rng.uniform(-0.04, 0.04, 4) + np.array([-0.24, -0.08, 0.08, 0.24]))
        blocks = ["pink_block", "blue_block"] if rng.uniform() < 0.5 else ["blue_block", "pink_block"]
        order = ["left_trash", *blocks, "right_trash"]
        objects = {
            name: [float(rng.uniform(0.36, 0.44)), float(y)] for name, y in zip(order, ys, strict=True)
        }
        yaws = {name: float(rng.uniform(-0.5, 0.5)) for name in OBJECTS}
        return {"regions": regions, "objects": objects, "yaws": yaws}

    def _half(self, name: str) -> list[float]:
        b = self.block_half
        return list(self.trash_half) if "trash" in name else [b, b, b]

    def build(self, spec, layout: dict[str, Any]) -> list[GraspGroup]:
        for color, center in layout["regions"].items():
            add_region(spec, f"region_{color}", center, self.region_half, color)
        for name in OBJECTS:
            half = self._half(name)
            add_free_body(spec, name, [*layout["objects"][name], half[2]], "box", half, COLORS_OF[name], 0.04)
        return [GraspGroup("objects", OBJECTS)]

    def reset(self, env) -> None:
        import mujoco

        for name in OBJECTS:
            yaw = env.layout["yaws"][name]
            env.set_free_body(
                name,
                [*env.layout["objects"][name], self._half(name)[2]],
                np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
            )
        mujoco.mj_forward(env.model, env.data)

    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        return (
            "Sort the blocks onto green and the trash onto red.",
            "Place the left trash on red, both LEGO blocks on green, then the right trash on red.",
            "Could you sort the blocks to the green paper and trash to the red?",
        )

    def subtask_instructions(self, layout, subtask: int, instructions) -> tuple[str, str, str]:
        name = OBJECTS[subtask]
        obj, color = PHRASES[name], TARGETS[name]
        return (
            f"Place the {obj} on the {color} paper.",
            f"Move the {obj} above the {color} paper, lower it, and release it there.",
            f"Could you put the {obj} on the {color} paper?",
        )

    def _slot(self, layout, name: str) -> np.ndarray:
        """Where the expert places ``name``: two slots per paper, one per object."""
        color = TARGETS[name]
        center = np.asarray(layout["regions"][color], float)
        mates = [n for n in OBJECTS if TARGETS[n] == color]
        offset = -0.045 if mates.index(name) == 0 else 0.045
        return center + np.array([0.0, offset])

    def before_subtask(self, env, subtask: int) -> None:
        """The appendix's scripted grasp: release what is held, grasp object ``subtask``, lift it."""
        name = OBJECTS[subtask]
        pos = env.body_pos(name)
        T = env.body_pose(name)
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        top = self._half(name)[2]
        plan = env.plan(
            [
                Waypoint(
                    tuple(env.tcp_pose()[:3, 3]),
                    float(np.arctan2(env.tcp_pose()[1, 0], env.tcp_pose()[0, 0])),
                    1.0,
                    0.3,
                    "open",
                ),
                Waypoint((pos[0], pos[1], 0.14), yaw, 1.0, 1.2, "scripted_reach"),
                Waypoint((pos[0], pos[1], pos[2] + 0.3 * top), yaw, 1.0, 0.7, "scripted_descend"),
                Waypoint((pos[0], pos[1], pos[2] + 0.3 * top), yaw, 0.0, 0.4, "scripted_grasp"),
                Waypoint(self.carry_pos, 0.0, 0.0, 1.2, "scripted_carry"),
            ]
        )
        env.execute(plan)

    def expert(self, env, subtask: int) -> JointTrajectory:
        name = OBJECTS[subtask]
        x, y = self._slot(env.layout, name)
        release_z = self._half(name)[2] + 0.01
        return env.plan(
            [
                Waypoint((x, y, 0.14), 0.0, 0.0, 1.3, "move"),
                Waypoint((x, y, release_z), 0.0, 0.0, 0.7, "lower"),
                Waypoint((x, y, release_z), 0.0, 1.0, 0.4, "release"),
                Waypoint((x, y, 0.18), 0.0, 1.0, 0.7, "retreat"),
            ]
        )

    def subtask_success(self, env, subtask: int) -> bool:
        name = OBJECTS[subtask]
        pos = env.body_pos(name)
        center = env.layout["regions"][TARGETS[name]]
        resting = pos[2] < self._half(name)[2] + self.rest_tolerance
        return in_region(pos, center, self.region_half) and bool(resting) and not env.is_attached(name)

    def success(self, env) -> SuccessResult:
        flags = tuple(self.subtask_success(env, k) for k in range(len(OBJECTS)))
        detail = {name: env.body_pos(name).tolist() for name in OBJECTS}
        return SuccessResult(all(flags), flags, detail)
