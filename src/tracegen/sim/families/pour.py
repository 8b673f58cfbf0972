"""``pour``: tilt a cup of beads over a bowl so the beads fall in (the cup starts in the hand).

The cup is a thin-walled cylinder (a polygon of wall boxes) holding a few small beads. The expert carries
it beside the bowl, tilts it by ``tilt`` about the horizontal axis perpendicular to the base-bowl
direction, so it pours towards the base or away from it (``Reach.pour_toward_base``, whichever the
embodiment's wrist does best; both keep the tool in the arm's radial plane, which the 5-DoF arm needs),
holds, and turns it back upright. Success: at least ``min_fraction`` of the beads lie inside the bowl.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.geometry import rotvec_to_matrix, tcp_down_rotation
from tracegen.sim.colors import rgba
from tracegen.sim.env import GraspGroup
from tracegen.sim.families.base import (
    OBJECT_COLORS,
    TARGET_COLORS,
    FamilyTask,
    PoseTarget,
    choose,
    item,
    plan_poses,
)
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory

CUP, BOWL = "cup", "bowl"
WALLS = 10
# Collision bits: the robot, table and floor use bit 1. The cup and beads use bit 2 only, so the held cup
# never fights the gripper's pads or palm (the grasp assist holds it); the bowl uses both bits, and an
# unrendered plate on the table top (bit 2, geom group 3) catches spilled beads.
BEAD_BITS, BOWL_BITS = 2, 3
HIDDEN_GROUP = 3


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return rotvec_to_matrix(np.asarray(axis, float) / np.linalg.norm(axis) * angle)


class PourTask(FamilyTask):
    """See the module docstring."""

    name = "pour"
    starts_grasped = True
    cup_radius = (0.026, 0.03)
    cup_half_height = (0.04, 0.05)
    bead_radius = 0.008
    beads = 4
    bowl_inner = (0.07, 0.085)
    bowl_wall = 0.035
    tilt = 2.1
    min_fraction = 0.5
    settle_s = 0.5

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        pts = self.reach.sample_xy(rng, 2, 0.17, margin=0.03)
        bowl_color = choose(rng, TARGET_COLORS)
        cup_color = choose(rng, OBJECT_COLORS, exclude=(bowl_color,))
        bead_color = choose(rng, OBJECT_COLORS, exclude=(cup_color, bowl_color))
        return {
            "cup": {
                "radius": float(rng.uniform(*self.cup_radius)),
                "half_height": float(rng.uniform(*self.cup_half_height)),
                "color": cup_color,
            },
            "bead_color": bead_color,
            "bowl": {
                "center": pts[1].tolist(),
                "inner_half": float(rng.uniform(*self.bowl_inner)),
                "color": bowl_color,
            },
            "start_pos": [
                float(pts[0][0]),
                float(pts[0][1]),
                self.reach.carry_z(float(rng.uniform(0.17, 0.22))),
            ],
            "start_yaw": float(rng.uniform(-0.5, 0.5)),
            "objects": [
                item("object", "cup", cup_color),
                item("object", "beads", bead_color),
                item("target", "bowl", bowl_color),
            ],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        import mujoco

        box = mujoco.mjtGeom.mjGEOM_BOX
        b = layout["bowl"]
        half, t, h = b["inner_half"], 0.006, self.bowl_wall
        bowl = spec.worldbody.add_body(name=BOWL, pos=[*b["center"], 0.0])
        bowl.add_geom(
            name="bowl/floor",
            type=box,
            size=[half + t, half + t, 0.002],
            pos=[0, 0, 0.002],
            rgba=rgba(b["color"]),
            contype=BOWL_BITS,
            conaffinity=BOWL_BITS,
        )
        for k, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
            size = [t / 2, half + t, h / 2] if sx else [half + t, t / 2, h / 2]
            bowl.add_geom(
                name=f"bowl/wall{k}",
                type=box,
                size=size,
                pos=[sx * (half + t / 2), sy * (half + t / 2), h / 2],
                rgba=rgba(b["color"]),
                contype=BOWL_BITS,
                conaffinity=BOWL_BITS,
            )
        c = layout["cup"]
        r, hh = c["radius"], c["half_height"]
        cup = spec.worldbody.add_body(name=CUP, pos=[0.3, 0.3, hh])
        cup.add_freejoint(name="cup/free")
        cup.add_geom(
            name="cup/bottom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[r, 0.003, 0],
            pos=[0, 0, -hh + 0.003],
            rgba=rgba(c["color"]),
            mass=0.03,
            contype=BEAD_BITS,
            conaffinity=BEAD_BITS,
        )
        wall_half = r * np.tan(np.pi / WALLS) + 0.002
        for k in range(WALLS):
            a = 2 * np.pi * k / WALLS
            cup.add_geom(
                name=f"cup/wall{k}",
                type=box,
                size=[0.0025, wall_half, hh],
                pos=[r * np.cos(a), r * np.sin(a), 0.0],
                quat=[float(np.cos(a / 2)), 0.0, 0.0, float(np.sin(a / 2))],
                rgba=rgba(c["color"]),
                mass=0.005,
                contype=BEAD_BITS,
                conaffinity=BEAD_BITS,
            )
        spec.worldbody.add_geom(
            name="pour/bead_catcher",
            type=box,
            size=[0.6, 0.6, 0.005],
            pos=[0.4, 0.0, -0.005],
            group=HIDDEN_GROUP,
            rgba=[1, 1, 1, 0],
            contype=BEAD_BITS,
            conaffinity=BEAD_BITS,
        )
        for k in range(self.beads):
            bead = spec.worldbody.add_body(name=f"bead{k}", pos=[0.3, 0.3 + 0.03 * k, 0.2])
            bead.add_freejoint(name=f"bead{k}/free")
            bead.add_geom(
                name=f"bead{k}/geom",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[self.bead_radius, 0, 0],
                rgba=rgba(layout["bead_color"]),
                mass=0.004,
                contype=BEAD_BITS,
                conaffinity=BEAD_BITS,
                friction=[0.3, 0.005, 0.0001],
            )
        return [GraspGroup("cup", (CUP,))]

    def reset(self, env) -> None:
        import mujoco

        lay = env.layout
        env.teleport_arm(env.ik(lay["start_pos"], lay["start_yaw"]), 0.0)
        T = env.tcp_pose()
        env.set_free_body(CUP, T[:3, 3])
        hh, r = lay["cup"]["half_height"], lay["cup"]["radius"]
        for k in range(self.beads):
            a = 2 * np.pi * k / self.beads
            off = 0.45 * (r - self.bead_radius) * np.array([np.cos(a), np.sin(a), 0.0])
            env.set_free_body(
                f"bead{k}",
                T[:3, 3] + off + np.array([0, 0, -hh + 0.006 + self.bead_radius * (1 + 2 * (k % 2))]),
            )
        mujoco.mj_forward(env.model, env.data)
        env.attach(CUP)

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        cup, bowl = layout["cup"]["color"], layout["bowl"]["color"]
        noun = choose(rng, ("cup", "mug", "beaker"))
        return (
            f"Pour the {cup} {noun}'s beads into the {bowl} bowl.",
            f"Move the {cup} {noun} beside the {bowl} bowl, tilt it until the beads fall in, then level it.",
            f"Could you tip the {cup} {noun}'s beads into the {bowl} bowl?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        lay = env.layout
        bowl = np.asarray(lay["bowl"]["center"], float)
        base = np.asarray(self.reach.base_xy, float)
        # Pour towards the base (the wrist swings the tool forward and up) or away from it, per embodiment:
        # the spherical-wrist arms run out of wrist pitch tilting back, the FR3 flips its wrist forward.
        d = base - bowl if self.reach.pour_toward_base else bowl - base
        d = np.array([*(d / max(np.linalg.norm(d), 1e-9)), 0.0])
        hh = lay["cup"]["half_height"]
        rim = self.bowl_wall + 0.03
        tcp = np.array([*(bowl - hh * np.sin(self.tilt) * d[:2]), rim + hh])
        R_up = tcp_down_rotation(lay["start_yaw"])
        axis = np.cross([0.0, 0.0, 1.0], d)
        R_tilt = _axis_rotation(axis, self.tilt) @ R_up
        R_half = _axis_rotation(axis, 0.5 * self.tilt) @ R_up
        above = tcp + np.array([0.0, 0.0, 0.05])
        return plan_poses(
            env,
            [
                PoseTarget(tuple(above), R_up, 0.0, 1.4, "carry"),
                PoseTarget(tuple(tcp), R_half, 0.0, 0.8, "tilt"),
                PoseTarget(tuple(tcp), R_tilt, 0.0, 0.8, "pour"),
                PoseTarget(tuple(tcp), R_tilt, 0.0, 0.8, "hold"),
                PoseTarget(tuple(above), R_up, 0.0, 1.0, "upright"),
            ],
        )

    def success(self, env) -> SuccessResult:
        b = env.layout["bowl"]
        T = env.body_pose(BOWL)
        inside = 0
        for k in range(self.beads):
            local = T[:3, :3].T @ (env.body_pos(f"bead{k}") - T[:3, 3])
            inside += bool((np.abs(local[:2]) <= b["inner_half"]).all() and local[2] < self.bowl_wall)
        frac = inside / self.beads
        ok = frac >= self.min_fraction
        return SuccessResult(ok, (ok,), {"beads_in_bowl": inside, "fraction": frac})
