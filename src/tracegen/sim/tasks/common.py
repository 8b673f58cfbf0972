"""Shared helpers for tasks: coloured regions, free objects, non-overlapping placement, colour names."""

from __future__ import annotations

import numpy as np

from tracegen.errors import InputError
from tracegen.robots.base import OBJECT_CONAFFINITY, WORLD_COLLISION_BIT
from tracegen.sim.colors import rgba

REGION_THICKNESS = 0.001
WORKSPACE_X = (0.36, 0.64)
WORKSPACE_Y = (-0.28, 0.28)


def add_region(spec, name: str, center_xy, half_xy, color: str) -> None:
    """A flat coloured paper on the table (visual only, does not collide)."""
    import mujoco

    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half_xy[0], half_xy[1], REGION_THICKNESS / 2],
        pos=[center_xy[0], center_xy[1], REGION_THICKNESS / 2],
        rgba=rgba(color),
        contype=0,
        conaffinity=0,
    )


def add_static_box(body, name: str, pos, half, color: str, collide: bool = True) -> None:
    """A box geom on a (static or moving) body."""
    import mujoco

    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        rgba=rgba(color),
        contype=WORLD_COLLISION_BIT if collide else 0,
        conaffinity=OBJECT_CONAFFINITY if collide else 0,
    )


def add_free_body(
    spec, name: str, pos, geom_type: str, size, color: str, mass: float, friction=(0.8, 0.01, 0.001)
):
    """A free-floating rigid object with one geom; returns the body spec (add more geoms to it if needed)."""
    import mujoco

    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}/free")
    kind = {
        "box": mujoco.mjtGeom.mjGEOM_BOX,
        "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    }[geom_type]
    body.add_geom(
        name=f"{name}/geom",
        type=kind,
        size=list(size),
        rgba=rgba(color),
        mass=mass,
        friction=list(friction),
        condim=4,
        contype=WORLD_COLLISION_BIT,
        conaffinity=OBJECT_CONAFFINITY,
    )
    return body


def sample_separated(
    rng: np.random.Generator,
    count: int,
    min_dist: float,
    x_range=WORKSPACE_X,
    y_range=WORKSPACE_Y,
    max_tries: int = 2000,
) -> np.ndarray:
    """``count`` xy points (count, 2) uniformly in the ranges, pairwise at least ``min_dist`` apart."""
    for _ in range(max_tries):
        pts = np.stack([rng.uniform(*x_range, count), rng.uniform(*y_range, count)], axis=1)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(count) * 1e9
        if d.min() >= min_dist:
            return pts
    raise InputError(f"cannot place {count} objects {min_dist} m apart in x {x_range}, y {y_range}")


def in_region(xy, center, half, margin: float = 0.0) -> bool:
    """Whether a point lies inside an axis-aligned rectangle shrunk by ``margin``."""
    d = np.abs(np.asarray(xy, float)[:2] - np.asarray(center, float)[:2])
    return bool((d <= np.asarray(half, float) - margin).all())


def pick(rng: np.random.Generator, options) -> str:
    return str(options[int(rng.integers(len(options)))])
