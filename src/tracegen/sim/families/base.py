"""Shared parts of the pretraining task families: palettes, reach, objects, phrasing, pose planning.

A family is a :class:`tracegen.sim.tasks.base.Task` whose layouts are drawn inside the embodiment's
:class:`Reach` (so small arms get reachable layouts) and whose ``layout["objects"]`` summarises every
object and target (type, colour name, RGB) for the hold-out checks (:mod:`.held_out`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.geometry import yaw_quat
from tracegen.sim.colors import COLORS, rgba
from tracegen.sim.families.held_out import violations
from tracegen.sim.tasks.base import Task
from tracegen.sim.trajectory import JointTrajectory

# The families' palette (names in tracegen.sim.colors.COLORS; none is a held-out target colour nor near
# one; a test checks it). The order matters: layouts draw colours by index.
FAMILY_COLOR_NAMES = (
    "teal",
    "yellow",
    "orange",
    "white",
    "black",
    "grey",
    "cyan",
    "magenta",
    "gold",
    "brown",
    "lime",
    "sky",
    "beige",
    "olive",
    "maroon",
)
TARGET_COLORS = (
    "teal",
    "yellow",
    "orange",
    "white",
    "black",
    "grey",
    "cyan",
    "magenta",
    "gold",
    "sky",
    "beige",
)
OBJECT_COLORS = FAMILY_COLOR_NAMES
OBJECT_TYPES = ("cube", "cuboid", "cylinder")
IK_SUBSTEPS = 4  # IK solves per frame when planning full-pose (tilting) motions
OBJECT_NOUNS = {"cube": ("cube", "block"), "cuboid": ("brick", "box"), "cylinder": ("can", "cylinder")}


@dataclass(frozen=True)
class Reach:
    """Where an embodiment can work (world frame, metres) and how it touches things.

    x / y: layout ranges of object centres.  max_z: highest TCP height the family may ask for.
    push_dz: TCP height above an object's centre when pushing it (negative for a hand: palm contact).
    pusher_half: half extent of the pushing part along the push direction.
    base_xy: robot base position.  pour_toward_base: the pour family tilts the cup towards the base
    (else away from it).
    """

    x: tuple[float, float] = (0.38, 0.62)
    y: tuple[float, float] = (-0.25, 0.25)
    max_z: float = 0.28
    push_dz: float = 0.0
    pusher_half: float = 0.012
    base_xy: tuple[float, float] = (0.0, 0.0)
    pour_toward_base: bool = True

    def sample_xy(
        self, rng: np.random.Generator, count: int, min_dist: float, margin: float = 0.0
    ) -> np.ndarray:
        """``count`` xy points (count, 2) in the reach (shrunk by ``margin``), ``min_dist`` apart."""
        x = (self.x[0] + margin, self.x[1] - margin)
        y = (self.y[0] + margin, self.y[1] - margin)
        for _ in range(2000):
            pts = np.stack([rng.uniform(*x, count), rng.uniform(*y, count)], axis=1)
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(count) * 1e9
            if d.min() >= min_dist:
                return pts
        raise InputError(f"cannot place {count} items {min_dist} m apart in x {x}, y {y}")

    def carry_z(self, wanted: float) -> float:
        return float(min(wanted, self.max_z))


def item(role: str, kind: str, color: str) -> dict[str, Any]:
    """One entry of ``layout["objects"]``."""
    return {"role": role, "type": kind, "color": color, "rgb": list(COLORS[color])}


def choose(rng: np.random.Generator, options, exclude=()) -> str:
    pool = [o for o in options if o not in exclude]
    return str(pool[int(rng.integers(len(pool)))])


def sample_object(rng: np.random.Generator, exclude_colors=()) -> dict[str, Any]:
    """A random graspable object: type, colour, half sizes (m) and yaw."""
    kind = choose(rng, OBJECT_TYPES)
    if kind == "cube":
        h = float(rng.uniform(0.018, 0.024))
        half = [h, h, h]
    elif kind == "cuboid":
        half = [
            float(rng.uniform(0.016, 0.022)),
            float(rng.uniform(0.028, 0.04)),
            float(rng.uniform(0.016, 0.022)),
        ]
    else:
        r = float(rng.uniform(0.017, 0.023))
        half = [r, r, float(rng.uniform(0.022, 0.035))]
    return {
        "kind": kind,
        "color": choose(rng, OBJECT_COLORS, exclude_colors),
        "half": half,
        "yaw": float(rng.uniform(-0.8, 0.8)),
    }


def add_object(spec, name: str, obj: dict[str, Any], pos) -> None:
    """A free rigid object from :func:`sample_object` at ``pos`` (its centre)."""
    import mujoco

    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=yaw_quat(obj["yaw"]))
    body.add_freejoint(name=f"{name}/free")
    hx, hy, hz = obj["half"]
    geom_type, size = (
        (mujoco.mjtGeom.mjGEOM_CYLINDER, [hx, hz, 0])
        if obj["kind"] == "cylinder"
        else (mujoco.mjtGeom.mjGEOM_BOX, [hx, hy, hz])
    )
    body.add_geom(
        name=f"{name}/geom",
        type=geom_type,
        size=size,
        rgba=rgba(obj["color"]),
        mass=0.05,
        friction=[0.8, 0.01, 0.001],
        condim=4,
    )


def add_flat(spec, name: str, center_xy, half_xy, color: str, yaw: float = 0.0) -> None:
    """A flat coloured sheet on the table (visual only)."""
    import mujoco

    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half_xy[0], half_xy[1], 0.0005],
        pos=[center_xy[0], center_xy[1], 0.0005],
        quat=yaw_quat(yaw),
        rgba=rgba(color),
        contype=0,
        conaffinity=0,
    )


def add_box_geom(body, name: str, pos, half, color: str, collide: bool = True) -> None:
    import mujoco

    flag = 1 if collide else 0
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        rgba=rgba(color),
        contype=flag,
        conaffinity=flag,
    )


def grasp_yaw(obj_yaw: float, kind: str) -> float:
    """Hand yaw that closes the fingers across the object's short side (fingers slide along TCP y)."""
    return float(obj_yaw + (np.pi / 2 if kind == "cuboid" else 0.0))


def object_phrase(obj: dict[str, Any], rng: np.random.Generator) -> str:
    return f"{obj['color']} {choose(rng, OBJECT_NOUNS[obj['kind']])}"


class FamilyTask(Task):
    """A pretraining family: layouts inside ``reach``, hold-out rules checked on every layout."""

    family: str = "family"

    def __init__(self, reach: Reach | None = None) -> None:
        self.reach = reach or Reach()

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        layout = self.draw_layout(rng)
        problems = violations(self.name, layout)
        if problems:
            raise InputError(f"family {self.name}: layout breaks the hold-out rules ({'; '.join(problems)})")
        return layout

    def draw_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        """The family's random layout, with an ``objects`` summary (see :func:`item`)."""
        raise NotImplementedError

    def subtask_success(self, env, subtask: int) -> bool:
        return self.success(env).success


# ---------------------------------------------------------------------- full-pose planning (tilts)


@dataclass(frozen=True)
class PoseTarget:
    """A TCP pose target: position (3,) m, rotation (3, 3), held opening, duration (s), label."""

    pos: tuple[float, float, float]
    R: np.ndarray
    opening: float
    duration_s: float
    label: str


def plan_poses(env, targets: list[PoseTarget]) -> JointTrajectory:
    """Joint (or hand mocap) trajectory through full TCP poses: min-jerk position, geodesic rotation.

    Robots: mink IK per frame (:meth:`tracegen.sim.env.SimEnv.solve_tcp`). The hand stand-in plans its
    own human-like path (:meth:`tracegen.sim.hand_env.HandEnv.plan_poses`).
    """
    import mujoco

    from tracegen.geometry import matrix_to_rotvec, rotvec_to_matrix
    from tracegen.sim.hand_env import HandEnv, PoseWaypoint
    from tracegen.sim.trajectory import min_jerk

    if isinstance(env, HandEnv):
        return env.plan_poses([PoseWaypoint(t.pos, t.R, t.opening, t.duration_s, t.label) for t in targets])
    fps = env.config.physics.fps
    scratch = mujoco.MjData(env.model)
    q = env.data.ctrl[env.robot.arm_actuators].copy()
    scratch.qpos[:] = env.data.qpos
    scratch.qpos[env.robot.arm_qpos] = q
    mujoco.mj_kinematics(env.model, scratch)
    pos = scratch.site_xpos[env.robot.tcp_site].copy()
    R = scratch.site_xmat[env.robot.tcp_site].reshape(3, 3).copy()
    rows_q, rows_open, events = [], [], []
    for t in targets:
        steps = max(1, round(t.duration_s * fps))
        target, R_t = np.asarray(t.pos, float), np.asarray(t.R, float)
        rv = matrix_to_rotvec(R_t @ R.T)
        start = len(rows_q)
        for k in range(1, steps + 1):
            # Track the pose through IK sub-steps so large rotations stay on one IK branch (no flips).
            for sub in range(1, IK_SUBSTEPS):
                s = float(min_jerk(np.array((k - 1 + sub / IK_SUBSTEPS) / steps)))
                q, _ = env.solve_tcp(pos + s * (target - pos), rotvec_to_matrix(s * rv) @ R, q)
            s = float(min_jerk(np.array(k / steps)))
            q, _ = env.solve_tcp(pos + s * (target - pos), rotvec_to_matrix(s * rv) @ R, q)
            rows_q.append(q)
            rows_open.append(t.opening)
        events.append((t.label, start, len(rows_q)))
        pos, R = target, R_t
    return JointTrajectory(np.array(rows_q), np.array(rows_open), tuple(events))
