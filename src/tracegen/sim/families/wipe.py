"""``wipe``: wipe a spill off the table with a sponge held in the hand (zig-zag strokes over the spill).

The sponge starts in the hand above the table. The expert lowers it onto the spill and wipes ``strokes``
strokes across it, then lifts it. Success (from the recorded sponge poses): at least ``min_coverage`` of
sample points of the spill were under the sponge while the sponge touched the table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.sim.colors import rgba
from tracegen.sim.env import GraspGroup
from tracegen.sim.families.base import FamilyTask, add_flat, choose, item
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory, Waypoint

SPONGE = "sponge"
SPILL_COLORS = ("brown", "black", "grey", "gold", "teal")
SPONGE_COLORS = ("yellow", "lime", "sky", "orange", "magenta")
CONTACT_Z = 0.006


class WipeTask(FamilyTask):
    """See the module docstring."""

    name = "wipe"
    starts_grasped = True
    sponge_half = (0.045, 0.03, 0.012)
    spill_half = ((0.035, 0.06), (0.03, 0.05))
    strokes = 4
    min_coverage = 0.85

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        c = self.reach.sample_xy(rng, 1, 0.0, margin=0.07)[0]
        spill = choose(rng, SPILL_COLORS)
        sponge = choose(rng, SPONGE_COLORS, exclude=(spill,))
        start = self.reach.sample_xy(rng, 1, 0.0, margin=0.03)[0]
        return {
            "spill": {
                "center": c.tolist(),
                "half": [float(rng.uniform(*self.spill_half[0])), float(rng.uniform(*self.spill_half[1]))],
                "color": spill,
            },
            "sponge_color": sponge,
            "start_pos": [float(start[0]), float(start[1]), self.reach.carry_z(0.18)],
            "yaw": float(rng.uniform(-0.4, 0.4)),
            "objects": [item("object", "sponge", sponge), item("target", "spill", spill)],
        }

    def build(self, spec, layout) -> list[GraspGroup]:
        import mujoco

        s = layout["spill"]
        add_flat(spec, "spill", s["center"], s["half"], s["color"])
        body = spec.worldbody.add_body(name=SPONGE, pos=[0.3, 0.3, 0.2])
        body.add_freejoint(name="sponge/free")
        body.add_geom(
            name="sponge/geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(self.sponge_half),
            rgba=rgba(layout["sponge_color"]),
            mass=0.02,
            friction=[0.6, 0.01, 0.001],
        )
        return [GraspGroup("sponge", (SPONGE,))]

    def _grip_z(self) -> float:
        """TCP height with the sponge's bottom 1 mm above the table (the sponge centre sits at the TCP)."""
        return self.sponge_half[2] + 0.001

    def reset(self, env) -> None:
        import mujoco

        lay = env.layout
        env.teleport_arm(env.ik(lay["start_pos"], lay["yaw"]), 0.0)
        T = env.tcp_pose()
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (T[:3, :3] @ np.diag([1.0, -1.0, -1.0])).ravel())
        env.set_free_body(SPONGE, T[:3, 3], quat)
        mujoco.mj_forward(env.model, env.data)
        env.attach(SPONGE)

    def instructions(self, layout, rng) -> tuple[str, str, str]:
        spill = choose(rng, ("spill", "stain", "mess"))
        color = layout["spill"]["color"]
        return (
            f"Wipe the {color} {spill} with the sponge.",
            f"Lower the sponge onto the {color} {spill}, rub back and forth across it, then lift it.",
            f"Could you clean up the {color} {spill} with the sponge?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        lay = env.layout
        cx, cy = lay["spill"]["center"]
        hx, hy = lay["spill"]["half"]
        yaw, z = lay["yaw"], self._grip_z()
        sx = hx + 0.01
        rows = np.linspace(-max(hy - 0.015, 0.0), max(hy - 0.015, 0.0), self.strokes)
        wps = [
            Waypoint((cx - sx, cy + rows[0], 0.08), yaw, 0.0, 1.2, "approach"),
            Waypoint((cx - sx, cy + rows[0], z), yaw, 0.0, 0.6, "lower"),
        ]
        for k, dy in enumerate(rows):
            x_end = cx + sx if k % 2 == 0 else cx - sx
            wps.append(Waypoint((x_end, cy + dy, z), yaw, 0.0, 0.7, f"stroke{k}"))
            if k + 1 < len(rows):
                wps.append(Waypoint((x_end, cy + rows[k + 1], z), yaw, 0.0, 0.3, f"shift{k}"))
        last = wps[-1].pos
        wps.append(Waypoint((last[0], last[1], 0.12), yaw, 0.0, 0.6, "lift"))
        return env.plan(wps)

    def success(self, env) -> SuccessResult:
        lay = env.layout
        b = env.body_id(SPONGE)
        xpos = np.stack(env.recording.body_xpos)[:, b]
        xquat = np.stack(env.recording.body_xquat)[:, b]
        cx, cy = lay["spill"]["center"]
        hx, hy = lay["spill"]["half"]
        gx, gy = np.meshgrid(np.linspace(cx - hx, cx + hx, 7), np.linspace(cy - hy, cy + hy, 7))
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        covered = np.zeros(len(pts), bool)
        touching = xpos[:, 2] - self.sponge_half[2] < CONTACT_Z
        for t in np.nonzero(touching)[0]:
            w, x, y, z = xquat[t]
            yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            rel = pts - xpos[t, :2]
            c, s = np.cos(yaw), np.sin(yaw)
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
            covered |= (np.abs(local) <= np.asarray(self.sponge_half[:2])).all(axis=1)
        coverage = float(covered.mean())
        ok = coverage >= self.min_coverage
        return SuccessResult(ok, (ok,), {"coverage": coverage, "touching_frames": int(touching.sum())})
