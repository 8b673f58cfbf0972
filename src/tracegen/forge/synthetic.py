"""Synthetic RGB-D sequences with exact ground truth: textured planes seen by a moving camera.

Used by the tests and benchmarks (``benchmarks/forge_accuracy.py``) wherever a known answer is
needed: every pixel's surface point is known, so the true (u, v, z) of any query point in the query
camera, and its visibility, follow exactly from the planes' and camera's known motion.
Rendering is exact ray-plane intersection with bilinear texture lookup (numpy + OpenCV).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracegen import geometry
from tracegen.io import atomic_write_text


def texture(size: int, seed: int) -> np.ndarray:
    """A (size, size, 3) uint8 multi-scale noise texture (corner-rich, good for point tracking)."""
    import cv2

    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size, 3), np.float32)
    for cells, weight in ((4, 1.0), (16, 0.7), (64, 0.5)):
        grid = rng.random((cells, cells, 3)).astype(np.float32)
        acc += weight * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
    acc -= acc.min()
    acc /= max(float(acc.max()), 1e-6)
    return (acc * 255).astype(np.uint8)


def rotation_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation matrix R = Rz @ Ry @ Rx (radians)."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass
class Plane:
    """A textured rectangle: object frame z = 0, extent [0, size_u] x [0, size_v] metres.

    poses: (T, 4, 4) ``T_world_obj`` per frame (rigid motion of the plane).
    """

    size: tuple[float, float]
    poses: np.ndarray
    tex: np.ndarray


@dataclass
class SyntheticScene:
    """Planes, intrinsics K (3, 3) and camera poses ``T_world_cam`` (T, 4, 4); image (W, H)."""

    width: int
    height: int
    K: np.ndarray
    T_world_cam: np.ndarray
    planes: list[Plane] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return len(self.T_world_cam)

    def _hits(self, t: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of pixel rays (M, 2) at frame t: depth (M,), plane index (M,), object xy (M, 2)."""
        Kinv = np.linalg.inv(self.K)
        rays = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ Kinv.T  # camera dirs with z = 1
        Rc, tc = self.T_world_cam[t][:3, :3], self.T_world_cam[t][:3, 3]
        dirs_w = rays @ Rc.T
        best = np.full(len(uv), np.inf)
        which = np.full(len(uv), -1)
        coords = np.zeros((len(uv), 2))
        for i, plane in enumerate(self.planes):
            Ro, to = plane.poses[t][:3, :3], plane.poses[t][:3, 3]
            o = (tc - to) @ Ro  # camera centre in object coordinates (R^T (c - t))
            d = dirs_w @ Ro
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -o[2] / d[:, 2]
            p = o[None, :2] + s[:, None] * d[:, :2]
            inside = (
                (s > 1e-6)
                & (p[:, 0] >= 0)
                & (p[:, 0] < plane.size[0])
                & (p[:, 1] >= 0)
                & (p[:, 1] < plane.size[1])
            )
            closer = inside & (s < best)
            best = np.where(closer, s, best)
            which = np.where(closer, i, which)
            coords[closer] = p[closer]
        return best, which, coords

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame t as (rgb (H, W, 3) uint8, depth (H, W) float32 metres, 0 where no surface)."""
        import cv2

        vv, uu = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
        depth, which, coords = self._hits(t, uv)
        rgb = np.zeros((len(uv), 3), np.uint8)
        for i, plane in enumerate(self.planes):
            sel = which == i
            if not sel.any():
                continue
            th, tw = plane.tex.shape[:2]
            mx = np.zeros(len(uv), np.float32)
            my = np.zeros(len(uv), np.float32)
            mx[sel] = coords[sel, 0] / plane.size[0] * tw - 0.5
            my[sel] = coords[sel, 1] / plane.size[1] * th - 0.5
            shape = (self.height, self.width)
            sampled = cv2.remap(
                plane.tex,
                mx.reshape(shape),
                my.reshape(shape),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REFLECT,
            )
            rgb[sel] = sampled.reshape(-1, 3)[sel]
        depth = np.where(which >= 0, depth, 0.0)
        return rgb.reshape(self.height, self.width, 3), depth.reshape(self.height, self.width).astype(
            np.float32
        )

    def ground_truth(self, query_frame: int, uv: np.ndarray, num_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """True tracks of query pixels (N, 2) at ``query_frame`` for ``num_steps`` frames.

        Returns uvz (N, num_steps, 3) in the query camera (u, v pixels; z metres; NaN for pixels
        that hit no surface) and visibility (N, num_steps) in the moving camera (not occluded).
        """
        q = query_frame
        _, which, coords = self._hits(q, uv)
        n = len(uv)
        out = np.full((n, num_steps, 3), np.nan)
        vis = np.zeros((n, num_steps), bool)
        T_refcam_world = geometry.invert_transform(self.T_world_cam[q])
        for k in range(num_steps):
            t = q + k
            world = np.full((n, 3), np.nan)
            for i, plane in enumerate(self.planes):
                sel = which == i
                local = np.concatenate([coords[sel], np.zeros((sel.sum(), 1))], axis=1)
                world[sel] = geometry.transform_points(plane.poses[t], local)
            hit = which >= 0
            ref = geometry.transform_points(T_refcam_world, world[hit])
            out[hit, k] = geometry.project_uvz(ref, self.K)
            cam = geometry.transform_points(geometry.invert_transform(self.T_world_cam[t]), world[hit])
            uv_t = cam[:, :2] / cam[:, 2:3] * np.diag(self.K)[:2] + self.K[:2, 2]
            inside = (
                (uv_t[:, 0] >= 0)
                & (uv_t[:, 0] <= self.width - 1)
                & (uv_t[:, 1] >= 0)
                & (uv_t[:, 1] <= self.height - 1)
            )
            seen_depth, _, _ = self._hits(t, uv_t)
            vis[hit, k] = inside & (np.abs(seen_depth - cam[:, 2]) < 1e-3 * cam[:, 2] + 1e-4)
        return out, vis


def make_scene(
    num_frames: int = 24,
    size: tuple[int, int] = (96, 72),
    camera: str = "fixed",
    object_shift_m: tuple[float, float, float] = (0.25, 0.05, -0.15),
    camera_shift_m: float = 0.08,
    camera_rot_rad: float = 0.06,
    seed: int = 0,
) -> SyntheticScene:
    """A textured wall at 2 m and a textured card at about 1.2 m that slides by ``object_shift_m``.

    camera: ``fixed`` (identity pose), ``handheld`` (smooth translation up to ``camera_shift_m`` and
    rotation up to ``camera_rot_rad``) or ``pan`` (rotation only).
    """
    w, h = size
    K = geometry.intrinsics_from_fov(w, h, np.deg2rad(55.0))
    t = np.linspace(0.0, 1.0, num_frames)
    poses = np.repeat(np.eye(4)[None], num_frames, axis=0)
    if camera in ("handheld", "pan"):
        for i, s in enumerate(t):
            R = rotation_xyz(
                camera_rot_rad * np.sin(2.1 * s),
                camera_rot_rad * np.sin(3.0 * s + 0.5),
                0.5 * camera_rot_rad * s,
            )
            trans = (
                np.zeros(3)
                if camera == "pan"
                else camera_shift_m * np.array([np.sin(2.5 * s), 0.5 * np.sin(1.7 * s), 0.3 * s])
            )
            poses[i] = geometry.make_transform(R, trans)
    elif camera != "fixed":
        raise ValueError(f"camera: expected fixed, handheld or pan, got {camera!r}")
    wall_pose = geometry.make_transform(np.eye(3), np.array([-2.0, -1.5, 2.0]))
    wall = Plane((4.0, 3.0), np.repeat(wall_pose[None], num_frames, axis=0), texture(256, seed))
    card_poses = np.zeros((num_frames, 4, 4))
    start = np.array([-0.35, -0.2, 1.2])
    R_card = rotation_xyz(0.0, 0.25, 0.0)
    for i, s in enumerate(t):
        card_poses[i] = geometry.make_transform(R_card, start + s * np.asarray(object_shift_m))
    card = Plane((0.4, 0.35), card_poses, texture(128, seed + 1))
    return SyntheticScene(w, h, K, poses, [wall, card])


def write_rgbd_episode(
    scene: SyntheticScene,
    folder: str | Path,
    depth_unit_m: float = 0.001,
    with_poses: bool = True,
    with_intrinsics: bool = True,
    fps: float = 10.0,
    extra_meta: dict | None = None,
) -> Path:
    """Write ``scene`` as a ``tracegen.rgbd`` episode folder (docs/data-format.md §2)."""
    import cv2

    folder = Path(folder)
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    for i in range(scene.num_frames):
        rgb, depth = scene.render(i)
        cv2.imwrite(str(folder / "rgb" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        raw = np.clip(np.rint(depth / depth_unit_m), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), raw)
    arrays = {}
    if with_intrinsics:
        arrays["K"] = np.repeat(scene.K[None], scene.num_frames, axis=0)
    if with_poses:
        arrays["T_world_cam"] = scene.T_world_cam
    if arrays:
        np.savez(folder / "cameras.npz", **arrays)
    meta = {
        "format": "tracegen.rgbd",
        "version": 1,
        "fps": fps,
        "width": scene.width,
        "height": scene.height,
        "num_frames": scene.num_frames,
        "depth_unit_m": depth_unit_m,
        "instructions": ["Slide the card to the right."],
        "task": "slide card",
        "embodiment": "synthetic",
        "camera": "fixed",
        "source": "synthetic",
        **(extra_meta or {}),
    }
    atomic_write_text(folder / "meta.json", json.dumps(meta, indent=1))
    return folder
