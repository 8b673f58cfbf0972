"""``clothes``: fold a cloth in half (MuJoCo flex cloth, inextensible edges, self-collision).

The cloth is a ``flexcomp`` grid (nx x ny vertices, 7 x 7 by default). The episode starts with the
middle of its near edge (row j = 0) held by the gripper (the paper's "already grasped" protocol).
Folding brings that edge onto the far edge (row j = ny - 1). Success: every vertex of the near half
lies within ``tolerance`` (xy) of its mirror vertex across the fold line (mean and near-edge mean),
and the cloth is back on the table, released.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.geometry import yaw_quat
from tracegen.sim.colors import COLORS
from tracegen.sim.env import GraspGroup
from tracegen.sim.tasks.base import SuccessResult, Task
from tracegen.sim.tasks.common import pick
from tracegen.sim.trajectory import JointTrajectory, Waypoint

CLOTH = "cloth"
CLOTH_COLORS = ("navy", "charcoal", "blue", "red", "green")


class ClothesTask(Task):
    """See the module docstring."""

    name = "clothes"
    starts_grasped = True
    size_m = ((0.22, 0.26), (0.2, 0.24))  # along x (edge length), along y (fold direction)
    mass_kg = 0.05
    grasp_vertices = 3
    grip_clearance = 0.028
    mean_tolerance_m = 0.035
    edge_tolerance_m = 0.04
    rest_height_m = 0.05
    settle_s = 0.5

    def __init__(self, count: tuple[int, int] = (7, 7), selfcollide: str = "auto") -> None:
        """count: vertices along x (edge) and y (fold direction); odd, so the edge has a middle vertex.
        selfcollide: MuJoCo flex self-collision mode ("auto" keeps the folded layers apart; "none" is
        about 2x faster but lets the top layer sink into the bottom one). 7x7 is the default: 9x9 with
        self-collision costs about 2x the time (benchmarks/sim_speed.py)."""
        if count[0] % 2 == 0 or min(count) < 3:
            raise InputError(f"clothes: count must be >= 3 with an odd edge vertex count, got {count}")
        self.count = (int(count[0]), int(count[1]))
        self.selfcollide = selfcollide

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "center": [float(rng.uniform(0.44, 0.52)), float(rng.uniform(-0.12, 0.12))],
            "yaw": float(rng.uniform(-0.3, 0.3)),
            "size": [float(rng.uniform(*self.size_m[0])), float(rng.uniform(*self.size_m[1]))],
            "color": pick(rng, CLOTH_COLORS),
        }

    def vertex_body(self, i: int, j: int) -> str:
        return f"{CLOTH}/{CLOTH}_{i * self.count[1] + j}"

    def build(self, spec, layout: dict[str, Any]) -> list[GraspGroup]:
        import mujoco

        nx, ny = self.count
        sx, sy = layout["size"][0] / (nx - 1), layout["size"][1] / (ny - 1)
        r, g, b = COLORS[layout["color"]]
        xml = f"""<mujoco><worldbody>
          <flexcomp name="{CLOTH}" type="grid" count="{nx} {ny} 1" spacing="{sx} {sy} 0.01" pos="0 0 0.004"
                    radius="0.003" dim="2" mass="{self.mass_kg}" rgba="{r} {g} {b} 1">
            <contact condim="3" selfcollide="{self.selfcollide}" friction="0.9" solref="0.01 1"/>
            <edge equality="true" damping="0.002"/>
          </flexcomp></worldbody></mujoco>"""
        child = mujoco.MjSpec.from_string(xml)
        frame = spec.worldbody.add_frame(pos=[*layout["center"], 0.0], quat=yaw_quat(layout["yaw"]))
        spec.attach(child, prefix=f"{CLOTH}/", frame=frame)
        mid = nx // 2
        half = self.grasp_vertices // 2
        held = tuple(self.vertex_body(i, 0) for i in range(mid - half, mid + half + 1))
        return [GraspGroup("cloth_edge", held, mode="connect")]

    def edge_point(self, layout, j_row: int) -> np.ndarray:
        """World xy of the middle of row ``j_row`` of the flat cloth."""
        c = np.asarray(layout["center"])
        y = (j_row / (self.count[1] - 1) - 0.5) * layout["size"][1]
        yaw = layout["yaw"]
        return c + np.array([-np.sin(yaw) * y, np.cos(yaw) * y])

    def reset(self, env) -> None:
        import mujoco

        layout = env.layout
        near = self.edge_point(layout, 0)
        yaw = layout["yaw"] + np.pi / 2  # fingers close across the edge
        env.teleport_arm(env.ik([near[0], near[1], self.grip_clearance], yaw), 0.0)
        mujoco.mj_forward(env.model, env.data)
        for body in env.grasp_groups[0].bodies:
            env.attach(body)

    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        cloth = pick(rng, ["cloth", "towel", "garment"])
        color = layout["color"] if layout["color"] not in ("navy", "charcoal") else "dark"
        return (
            f"Fold the {color} {cloth} in half.",
            f"Lift the near edge of the {cloth}, bring it over to the far edge, and lay it down.",
            f"Could you fold the {cloth} in half for me?",
        )

    def expert(self, env, subtask: int) -> JointTrajectory:
        layout = env.layout
        near, far = self.edge_point(layout, 0), self.edge_point(layout, self.count[1] - 1)
        mid = 0.5 * (near + far)
        yaw = layout["yaw"] + np.pi / 2
        width = layout["size"][1]
        return env.plan(
            [
                Waypoint((near[0], near[1], 0.09), yaw, 0.0, 0.8, "lift"),
                Waypoint((mid[0], mid[1], 0.04 + 0.55 * width), yaw, 0.0, 1.2, "fold_over"),
                Waypoint((far[0], far[1], 0.07), yaw, 0.0, 1.0, "lay_down"),
                Waypoint((far[0], far[1], self.grip_clearance), yaw, 0.0, 0.6, "place"),
                Waypoint((far[0], far[1], self.grip_clearance), yaw, 1.0, 0.4, "release"),
                Waypoint((far[0], far[1], 0.15), yaw, 1.0, 0.8, "retreat"),
            ]
        )

    def vertex_grid(self, env) -> np.ndarray:
        """(nx, ny, 3) world positions of the cloth vertices."""
        import mujoco

        flex = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_FLEX, f"{CLOTH}/{CLOTH}")
        adr, num = env.model.flex_vertadr[flex], env.model.flex_vertnum[flex]
        return env.data.flexvert_xpos[adr : adr + num].reshape(self.count[0], self.count[1], 3)

    def success(self, env) -> SuccessResult:
        v = self.vertex_grid(env)
        ny = self.count[1]
        near_half = v[:, : ny // 2, :2]
        mirror = v[:, ::-1][:, : ny // 2, :2]
        dist = np.linalg.norm(near_half - mirror, axis=-1)
        mean_err, edge_err = float(dist.mean()), float(dist[:, 0].mean())
        resting = float(v[..., 2].max()) < self.rest_height_m
        released = not any(env.is_attached(b) for b in env.grasp_groups[0].bodies)
        ok = mean_err < self.mean_tolerance_m and edge_err < self.edge_tolerance_m and resting and released
        detail = {
            "mean_mirror_error_m": mean_err,
            "edge_mirror_error_m": edge_err,
            "resting": resting,
            "released": released,
        }
        return SuccessResult(ok, (ok,), detail)
