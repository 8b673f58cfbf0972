"""``push``: slide an object across the table onto a target region with the closed gripper (or the palm).

The expert lowers the closed gripper behind the object (opposite the push direction), pushes it in a
straight line until its centre reaches the region's centre, and retreats. Success: the object's centre
lies inside the region and the object was not grasped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.geometry import yaw_quat
from tracegen.sim.env import GraspGroup
from tracegen.sim.families.base import (
    TARGET_COLORS,
    FamilyTask,
    add_flat,
    add_object,
    choose,
    item,
    object_phrase,
    sample_object,
)
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory, Waypoint

OBJECT = "obj"


class PushTask(FamilyTask):
    """See the module docstring. ``distance`` is the push length range (m)."""

    name = "push"
    starts_grasped = False
    distance = (0.1, 0.16)
    region_half = 0.045
    clearance = 0.03

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        obj = sample_object(rng)
        obj["kind"] = choose(rng, ("cube", "cylinder"))
        h = float(rng.uniform(0.02, 0.026))
        obj["half"] = [h, h, h]
        (x0, x1), (y0, y1) = self.reach.x, self.reach.y
        for _ in range(1000):
            start = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            ang = rng.uniform(-np.pi, np.pi)
            end = start + rng.uniform(*self.distance) * np.array([np.cos(ang), np.sin(ang)])
            behind = start - (h + self.clearance + 0.03) * np.array([np.cos(ang), np.sin(ang)])
            ok = all(x0 <= p[0] <= x1 and y0 <= p[1] <= y1 for p in (end, behind))
            if ok:
                break
        color = choose(rng, TARGET_COLORS, exclude=(obj["color"],))
        obj["yaw"] = float(ang)
        return {
            "object": obj,
            "object_xy": start.tolist(),
            "direction": float(ang),
            "region": {"color": color, "center": end.tolist(), "half": [self.region_half, self.region_half]},
            "objects": [item("object", obj["kind"], obj["color"]), item("target", "region", color)],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        r = layout["region"]
        add_flat(spec, f"region_{r['color']}", r["center"], r["half"], r["color"], layout["direction"])
        obj = layout["object"]
        add_object(spec, OBJECT, obj, [*layout["object_xy"], obj["half"][2]])
        return []

    def reset(self, env) -> None:
        obj = env.layout["object"]
        env.set_free_body(
            OBJECT, np.array([*env.layout["object_xy"], obj["half"][2]]), np.asarray(yaw_quat(obj["yaw"]))
        )

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        obj, color = object_phrase(layout["object"], rng), layout["region"]["color"]
        verb = choose(rng, ("Push", "Slide", "Nudge"))
        return (
            f"{verb} the {obj} onto the {color} region.",
            f"Close the gripper, go behind the {obj}, push it forward until it sits on the {color} region.",
            f"Can you {verb.lower()} the {obj} over to the {color} spot?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        lay = env.layout
        h = lay["object"]["half"][2]
        d = np.array([np.cos(lay["direction"]), np.sin(lay["direction"])])
        reach = h + self.reach.pusher_half + 0.003
        start = np.asarray(lay["object_xy"]) - d * (reach + self.clearance)
        end = np.asarray(lay["region"]["center"]) - d * reach
        z = h + self.reach.push_dz
        yaw = float(lay["direction"])
        high = self.reach.carry_z(0.15)
        return env.plan(
            [
                Waypoint((*start, high), yaw, 0.0, 1.2, "approach"),
                Waypoint((*start, z), yaw, 0.0, 0.8, "descend"),
                Waypoint((*end, z), yaw, 0.0, 1.6, "push"),
                Waypoint((*(end - 0.03 * d), z + 0.01), yaw, 0.0, 0.4, "back_off"),
                Waypoint((*(end - 0.03 * d), high), yaw, 0.0, 0.7, "retreat"),
            ]
        )

    def success(self, env) -> SuccessResult:
        r = env.layout["region"]
        pos = env.body_pos(OBJECT)
        c, s = np.cos(env.layout["direction"]), np.sin(env.layout["direction"])
        rel = pos[:2] - np.asarray(r["center"])
        local = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
        inside = bool((np.abs(local) <= np.asarray(r["half"])).all())
        on_table = bool(pos[2] < env.layout["object"]["half"][2] + 0.012)
        ok = inside and on_table
        return SuccessResult(ok, (ok,), {"object_pos": pos.tolist(), "inside": inside, "on_table": on_table})
