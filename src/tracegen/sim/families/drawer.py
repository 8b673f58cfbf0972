"""``drawer``: open or close a drawer of a small cabinet by its handle bar.

The cabinet stands on the table facing the robot (its drawer slides towards -x, along a limited slide
joint). The expert grasps the bar (grasp assist welds it to the hand), pulls or pushes it along the
slide, and lets go. The cabinet and drawer do not collide (the slide joint's range bounds the motion).
Success: the slide is within ``tolerance`` of fully open / closed and the hand has let go.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.sim.colors import rgba
from tracegen.sim.env import GraspGroup
from tracegen.sim.families.base import TARGET_COLORS, FamilyTask, choose, item
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory, Waypoint

CABINET, DRAWER, HANDLE, SLIDE = "cabinet", "drawer", "drawer_handle", "drawer/slide"


class DrawerTask(FamilyTask):
    """See the module docstring. ``travel`` is the slide length range (m)."""

    name = "drawer"
    starts_grasped = False
    travel = (0.08, 0.12)
    half = (0.09, 0.12, 0.06)  # cabinet half size: depth (x), width (y), height (z)
    bar_out = 0.03
    tolerance = 0.02

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        hx = self.half[0]
        x = float(np.clip(rng.uniform(self.reach.x[1] - 0.02, self.reach.x[1] + 0.06), 0.0, None)) + hx
        y = float(rng.uniform(*self.reach.y) * 0.6)
        color = choose(rng, TARGET_COLORS)
        front = choose(rng, TARGET_COLORS, exclude=(color,))
        return {
            "mode": choose(rng, ("open", "close")),
            "center": [x, y],
            "travel": float(rng.uniform(*self.travel)),
            "color": color,
            "front_color": front,
            "objects": [item("target", "drawer", color), item("target", "drawer_front", front)],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        import mujoco

        hx, hy, hz = self.half
        box = mujoco.mjtGeom.mjGEOM_BOX
        cab = spec.worldbody.add_body(name=CABINET, pos=[*layout["center"], 0.0])
        t = 0.008
        for name, pos, size in (
            ("top", [0, 0, 2 * hz - t / 2], [hx, hy, t / 2]),
            ("left", [0, hy - t / 2, hz], [hx, t / 2, hz]),
            ("right", [0, -hy + t / 2, hz], [hx, t / 2, hz]),
            ("back", [hx - t / 2, 0, hz], [t / 2, hy, hz]),
            ("bottom", [0, 0, t / 2], [hx, hy, t / 2]),
        ):
            cab.add_geom(
                name=f"cabinet/{name}",
                type=box,
                pos=pos,
                size=size,
                rgba=rgba(layout["color"]),
                contype=0,
                conaffinity=0,
            )
        drawer = cab.add_body(name=DRAWER, pos=[0, 0, 0])
        drawer.add_joint(
            name=SLIDE,
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[-1, 0, 0],
            range=[0, layout["travel"]],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=8.0,
        )
        dz = hz - 0.012
        for name, pos, size in (
            ("front", [-hx + t / 2, 0, hz], [t / 2, hy - t, dz]),
            ("floor", [0, 0, hz - dz + 0.004], [hx - t, hy - 1.5 * t, 0.004]),
        ):
            drawer.add_geom(
                name=f"drawer/{name}",
                type=box,
                pos=pos,
                size=size,
                rgba=rgba(layout["front_color"]),
                contype=0,
                conaffinity=0,
                mass=0.2,
            )
        handle = drawer.add_body(name=HANDLE, pos=[-hx - self.bar_out, 0, hz])
        handle.add_geom(
            name="drawer/bar",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, -0.045, 0, 0, 0.045, 0],
            size=[0.007, 0, 0],
            rgba=[0.75, 0.75, 0.78, 1.0],
            contype=0,
            conaffinity=0,
            mass=0.05,
        )
        for s in (1, -1):
            handle.add_geom(
                name=f"drawer/post{'l' if s > 0 else 'r'}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[0, s * 0.04, 0, self.bar_out, s * 0.04, 0],
                size=[0.005, 0, 0],
                rgba=[0.75, 0.75, 0.78, 1.0],
                contype=0,
                conaffinity=0,
                mass=0.01,
            )
        return [GraspGroup("handle", (HANDLE,))]

    def _slide_adr(self, env) -> int:
        import mujoco

        j = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, SLIDE)
        return int(env.model.jnt_qposadr[j])

    def reset(self, env) -> None:
        if env.layout["mode"] == "close":
            env.data.qpos[self._slide_adr(env)] = env.layout["travel"]

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        verb, color = layout["mode"], layout["color"]
        noun = choose(rng, ("drawer", "cabinet drawer"))
        if verb == "open":
            return (
                f"Open the {noun} of the {color} cabinet.",
                f"Grasp the handle of the {color} cabinet's {noun}, pull it out fully, then release.",
                f"Could you pull open the {color} cabinet's {noun}?",
            )
        return (
            f"Close the {noun} of the {color} cabinet.",
            f"Grasp the handle of the open {noun}, push it back into the {color} cabinet, then let go.",
            f"Can you shut the {noun} on the {color} cabinet?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        lay = env.layout
        bar = env.body_pos(HANDLE)
        shift = lay["travel"] if lay["mode"] == "open" else -lay["travel"]
        goal = bar + np.array([-shift, 0.0, 0.0])
        yaw = np.pi / 2  # fingers close along world x, around the bar
        above = bar + np.array([0.0, 0.0, 0.1])
        return env.plan(
            [
                Waypoint(tuple(above), yaw, 1.0, 1.2, "approach"),
                Waypoint(tuple(bar), yaw, 1.0, 0.7, "descend"),
                Waypoint(tuple(bar), yaw, 0.0, 0.4, "grasp"),
                Waypoint(tuple(goal), yaw, 0.0, 1.4, lay["mode"]),
                Waypoint(tuple(goal), yaw, 1.0, 0.4, "release"),
                Waypoint(tuple(goal + np.array([-0.03, 0.0, 0.1])), yaw, 1.0, 0.7, "retreat"),
            ]
        )

    def success(self, env) -> SuccessResult:
        lay = env.layout
        q = float(env.data.qpos[self._slide_adr(env)])
        goal = lay["travel"] if lay["mode"] == "open" else 0.0
        reached = abs(q - goal) < self.tolerance
        released = not env.is_attached(HANDLE)
        ok = bool(reached and released)
        return SuccessResult(ok, (ok,), {"slide_m": q, "goal_m": goal, "released": released})
