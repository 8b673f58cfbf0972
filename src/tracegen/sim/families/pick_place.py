"""Pick-and-place families: to a coloured region, into a container, and stacking one object on another.

All start with the object resting on the table (the expert grasps it: approach, descend, close, lift,
carry, lower, release, retreat). Success is read from the simulator: the object rests released in or on
its target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.geometry import yaw_quat
from tracegen.sim.env import GraspGroup
from tracegen.sim.families.base import (
    TARGET_COLORS,
    FamilyTask,
    add_box_geom,
    add_flat,
    add_object,
    choose,
    grasp_yaw,
    item,
    object_phrase,
    sample_object,
)
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory, Waypoint

OBJECT = "obj"
APPROACH_DZ = 0.1
REST_TOLERANCE = 0.012


def pick_waypoints(env, obj: dict[str, Any], xy, carry_z: float) -> tuple[list[Waypoint], float]:
    """Approach, descend, close and lift an object resting at ``xy``; returns (waypoints, hand yaw)."""
    h = obj["half"][2]
    yaw = grasp_yaw(obj["yaw"], obj["kind"])
    x, y = xy
    return [
        Waypoint((x, y, h + APPROACH_DZ), yaw, 1.0, 1.2, "approach"),
        Waypoint((x, y, h), yaw, 1.0, 0.7, "descend"),
        Waypoint((x, y, h), yaw, 0.0, 0.4, "grasp"),
        Waypoint((x, y, carry_z), yaw, 0.0, 0.7, "lift"),
    ], yaw


def place_waypoints(xy, yaw: float, release_z: float, carry_z: float) -> list[Waypoint]:
    x, y = xy
    return [
        Waypoint((x, y, carry_z), yaw, 0.0, 1.2, "carry"),
        Waypoint((x, y, release_z), yaw, 0.0, 0.7, "lower"),
        Waypoint((x, y, release_z), yaw, 1.0, 0.4, "release"),
        Waypoint((x, y, release_z + APPROACH_DZ), yaw, 1.0, 0.7, "retreat"),
    ]


class _PickFamily(FamilyTask):
    starts_grasped = False

    def build_object(self, spec, layout) -> list[GraspGroup]:
        obj = layout["object"]
        add_object(spec, OBJECT, obj, [*layout["object_xy"], obj["half"][2]])
        return [GraspGroup("object", (OBJECT,))]

    def reset(self, env) -> None:
        obj = env.layout["object"]
        env.set_free_body(
            OBJECT, np.array([*env.layout["object_xy"], obj["half"][2]]), np.asarray(yaw_quat(obj["yaw"]))
        )

    def pick_and_place(self, env, target_xy, release_z: float) -> JointTrajectory:
        layout = env.layout
        carry = self.reach.carry_z(max(0.16, release_z + 0.06))
        pick, yaw = pick_waypoints(env, layout["object"], layout["object_xy"], carry)
        return env.plan(pick + place_waypoints(target_xy, yaw, release_z, carry))


class PlaceOnRegionTask(_PickFamily):
    """``place_region``: put the object on the region of the named colour (one or two distractors)."""

    name = "place_region"
    region_half = (0.045, 0.06)
    region_spacing = 0.13

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        n = 1 + int(rng.integers(1, 3))
        # Small reaches fit fewer regions: drop distractors until the regions fit.
        area = (self.reach.x[1] - self.reach.x[0]) * (self.reach.y[1] - self.reach.y[0])
        n = max(1, min(n, int(area / (2.2 * self.region_spacing**2))))
        pts = self.reach.sample_xy(rng, n + 1, self.region_spacing, margin=0.02)
        colors = list(rng.choice(TARGET_COLORS, n, replace=False))
        obj = sample_object(rng, exclude_colors=colors)
        half = float(rng.uniform(*self.region_half))
        regions = [
            {"color": str(c), "center": pts[i + 1].tolist(), "half": [half, half]}
            for i, c in enumerate(colors)
        ]
        return {
            "object": obj,
            "object_xy": pts[0].tolist(),
            "regions": regions,
            "objects": [item("object", obj["kind"], obj["color"])]
            + [
                item("target" if i == 0 else "distractor", "region", r["color"])
                for i, r in enumerate(regions)
            ],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        for i, r in enumerate(layout["regions"]):
            add_flat(spec, f"region{i}_{r['color']}", r["center"], r["half"], r["color"])
        return self.build_object(spec, layout)

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        obj, color = object_phrase(layout["object"], rng), layout["regions"][0]["color"]
        area = choose(rng, ("region", "square", "mat", "paper"))
        return (
            f"Place the {obj} on the {color} {area}.",
            f"Grasp the {obj}, lift it, move it over the {color} {area}, lower it and let go.",
            f"Could you set the {obj} down on the {color} {area}?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        h = env.layout["object"]["half"][2]
        return self.pick_and_place(env, env.layout["regions"][0]["center"], h + 0.008)

    def success(self, env) -> SuccessResult:
        region = env.layout["regions"][0]
        pos = env.body_pos(OBJECT)
        inside = bool((np.abs(pos[:2] - np.asarray(region["center"])) <= np.asarray(region["half"])).all())
        resting = bool(pos[2] < env.layout["object"]["half"][2] + REST_TOLERANCE)
        released = not env.is_attached(OBJECT)
        ok = inside and resting and released
        return SuccessResult(
            ok,
            (ok,),
            {"object_pos": pos.tolist(), "inside": inside, "resting": resting, "released": released},
        )


class PlaceInContainerTask(_PickFamily):
    """``place_container``: drop the object into an open bin (walls, floor) of the named colour."""

    name = "place_container"
    inner_half = (0.055, 0.075)
    wall_height = (0.04, 0.065)
    wall_thickness = 0.007

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        pts = self.reach.sample_xy(rng, 2, 0.2, margin=0.03)
        color = choose(rng, TARGET_COLORS)
        obj = sample_object(rng, exclude_colors=(color,))
        noun = choose(rng, ("bin", "tray", "basket", "container"))
        return {
            "object": obj,
            "object_xy": pts[0].tolist(),
            "bin": {
                "center": pts[1].tolist(),
                "inner_half": float(rng.uniform(*self.inner_half)),
                "wall_height": float(rng.uniform(*self.wall_height)),
                "yaw": float(rng.uniform(-0.5, 0.5)),
                "color": color,
                "noun": noun,
            },
            "objects": [item("object", obj["kind"], obj["color"]), item("target", "container", color)],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        b = layout["bin"]
        half, t, h = b["inner_half"], self.wall_thickness, b["wall_height"]
        body = spec.worldbody.add_body(name="bin", pos=[*b["center"], 0.0], quat=yaw_quat(b["yaw"]))
        add_box_geom(body, "bin/floor", [0, 0, 0.002], [half + t, half + t, 0.002], b["color"])
        for k, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
            size = [t / 2, half + t, h / 2] if sx else [half + t, t / 2, h / 2]
            add_box_geom(
                body, f"bin/wall{k}", [sx * (half + t / 2), sy * (half + t / 2), h / 2], size, b["color"]
            )
        return self.build_object(spec, layout)

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        obj, b = object_phrase(layout["object"], rng), layout["bin"]
        return (
            f"Put the {obj} into the {b['color']} {b['noun']}.",
            f"Pick up the {obj}, carry it above the {b['color']} {b['noun']}, lower it in and release.",
            f"Can you drop the {obj} in the {b['color']} {b['noun']}?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        b = env.layout["bin"]
        return self.pick_and_place(
            env, b["center"], b["wall_height"] + env.layout["object"]["half"][2] + 0.02
        )

    def success(self, env) -> SuccessResult:
        b = env.layout["bin"]
        T = env.body_pose("bin")
        local = T[:3, :3].T @ (env.body_pos(OBJECT) - T[:3, 3])
        inside = bool((np.abs(local[:2]) <= b["inner_half"]).all())
        below_rim = bool(local[2] < b["wall_height"])
        released = not env.is_attached(OBJECT)
        ok = inside and below_rim and released
        return SuccessResult(
            ok, (ok,), {"object_in_bin": local.tolist(), "inside": inside, "below_rim": below_rim}
        )


class StackTask(_PickFamily):
    """``stack``: put the top cube on the base cube (two cubes of different colours)."""

    name = "stack"
    base_half = (0.024, 0.03)

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        pts = self.reach.sample_xy(rng, 2, 0.13, margin=0.02)
        base_color = choose(rng, TARGET_COLORS)
        top = sample_object(rng, exclude_colors=(base_color,))
        top["kind"] = "cube"
        h = float(rng.uniform(0.018, 0.022))
        top["half"] = [h, h, h]
        bh = float(rng.uniform(*self.base_half))
        return {
            "object": top,
            "object_xy": pts[0].tolist(),
            "base": {
                "color": base_color,
                "half": bh,
                "xy": pts[1].tolist(),
                "yaw": float(rng.uniform(-0.6, 0.6)),
            },
            "objects": [item("object", "cube", top["color"]), item("target", "cube", base_color)],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        b = layout["base"]
        body = spec.worldbody.add_body(name="base_cube", pos=[*b["xy"], b["half"]], quat=yaw_quat(b["yaw"]))
        add_box_geom(body, "base_cube/geom", [0, 0, 0], [b["half"]] * 3, b["color"])
        return self.build_object(spec, layout)

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        top, base = layout["object"]["color"], layout["base"]["color"]
        noun = choose(rng, ("block", "cube"))
        return (
            f"Stack the {top} {noun} on the {base} {noun}.",
            f"Pick up the {top} {noun}, hold it over the {base} {noun}, lower it on top and release.",
            f"Could you put the {top} {noun} on top of the {base} one?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        b = env.layout["base"]
        return self.pick_and_place(env, b["xy"], 2 * b["half"] + env.layout["object"]["half"][2] + 0.006)

    def success(self, env) -> SuccessResult:
        b = env.layout["base"]
        pos = env.body_pos(OBJECT)
        h = env.layout["object"]["half"][2]
        on_top = bool(np.linalg.norm(pos[:2] - np.asarray(b["xy"])) < b["half"])
        height_ok = bool(abs(pos[2] - (2 * b["half"] + h)) < REST_TOLERANCE)
        released = not env.is_attached(OBJECT)
        ok = on_top and height_ok and released
        return SuccessResult(
            ok, (ok,), {"object_pos": pos.tolist(), "on_top": on_top, "height_ok": height_ok}
        )
