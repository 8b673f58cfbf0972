"""Exact ground-truth 3D traces from a simulated episode (the labels TraceForge is measured against).

For a query frame q and a query grid, the surface point under each grid pixel is found from the
rendered depth and segmentation of frame q (the segmentation tells the body). Rigid bodies: the point is
fixed in its body's frame, so its world position at every later frame follows the recorded body pose.
Cloth (flex): the point is fixed in barycentric coordinates of the nearest cloth triangle (plus its
normal offset), so it follows the recorded vertices. All positions are projected into the query camera
with :func:`tracegen.geometry.world_to_reference_uvz`; visibility at frame t is a depth test against
frame t's rendered depth. ``episode_ground_truth(episode_dir, q)`` does this for a saved episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.io import open_npz, read_json
from tracegen.sim.state import flex_topology, load_sim_depth
from tracegen.trace import Trace, TraceMeta, TraceSpec, query_grid, sample_depth_at

VISIBILITY_TOL_M = 0.012
VISIBILITY_TOL_REL = 0.02


@dataclass
class SimGroundTruth:
    """Everything needed to track any surface point of an episode.

    depth: (T, H, W) float32 metres (0 = none).  labels: (T, H, W) int32 (geom id, ngeom + flex id, -1).
    K: (T, 3, 3).  T_world_cam: (T, 4, 4).  body_xpos (T, B, 3), body_xquat (T, B, 4) wxyz.
    flexvert_xpos: (T, V, 3).  geom_bodyid: (G,).  flex_vertadr / flex_elem: per flex, its first vertex
    and its triangles (E, 3) of flex-local vertex indices.
    """

    depth: np.ndarray
    labels: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    body_xpos: np.ndarray
    body_xquat: np.ndarray
    flexvert_xpos: np.ndarray
    geom_bodyid: np.ndarray
    flex_vertadr: list[int]
    flex_elem: list[np.ndarray]
    episode: str = ""
    embodiment: str = "fr3"
    task: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.depth.shape[0])

    @property
    def ngeom(self) -> int:
        return int(self.geom_bodyid.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.depth.shape[2]), int(self.depth.shape[1])

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_env(cls, env) -> SimGroundTruth:
        """From a :class:`~tracegen.sim.env.SimEnv` recorded with ``render=True``."""
        rec = env.recording
        if len(rec.frames) != rec.num_frames or not rec.frames:
            raise InputError("ground truth needs an env recorded with render=True")
        return cls(
            depth=np.stack([f.depth for f in rec.frames]),
            labels=np.stack([f.labels for f in rec.frames]),
            K=np.stack(rec.K),
            T_world_cam=np.stack(rec.T_world_cam),
            body_xpos=np.stack(rec.body_xpos),
            body_xquat=np.stack(rec.body_xquat),
            flexvert_xpos=np.stack(rec.flexvert_xpos),
            geom_bodyid=env.model.geom_bodyid.copy(),
            **flex_topology(env.model),
            task=env.task.name,
            embodiment=env.robot_spec.name,
        )

    @classmethod
    def load(cls, episode_dir: str | Path) -> SimGroundTruth:
        """From an episode folder written by :func:`tracegen.sim.episode.write_episode`."""
        root = Path(episode_dir)
        state_path, scene_path, cams = (
            root / "sim" / "state.npz",
            root / "sim" / "scene.json",
            root / "cameras.npz",
        )
        for path in (state_path, scene_path, cams):
            if not path.is_file():
                raise InputError(f"{root}: not a simulated episode (missing {path.relative_to(root)})")
        scene = read_json(scene_path, "scene")
        meta = read_json(root / "meta.json", "episode metadata")
        with open_npz(cams, "cameras") as c:
            K, T_world_cam = np.asarray(c["K"]), np.asarray(c["T_world_cam"])
        with open_npz(state_path, "simulator state") as s:
            state = {
                "depth": load_sim_depth(s),
                "labels": s["labels"].astype(np.int32),
                "body_xpos": s["body_xpos"],
                "body_xquat": s["body_xquat"],
                "flexvert_xpos": s["flexvert_xpos"],
            }
        try:
            layout = {
                "geom_bodyid": np.asarray(scene["geom_bodyid"], int),
                "flex_vertadr": [int(a) for a in scene["flex_vertadr"]],
                "flex_elem": [np.asarray(e, int).reshape(-1, 3) for e in scene["flex_elem"]],
            }
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"{scene_path}: not a simulator scene ({type(err).__name__}: {err})") from None
        return cls(
            **state,
            **layout,
            K=K,
            T_world_cam=T_world_cam,
            episode=root.name,
            embodiment=str(meta.get("embodiment", "fr3")),
            task=str(meta.get("task", "")),
        )

    # ------------------------------------------------------------------ tracking

    def track(self, query_frame: int, uv_pixels: np.ndarray, end_frame: int | None = None) -> TrackedPoints:
        """World trajectories (N, T', 3) of the surface points under ``uv_pixels`` (N, 2) of ``query_frame``.

        T' = end_frame - query_frame frames (end_frame defaults to the episode's end, exclusive).
        """
        q = self._check_frame(query_frame)
        end = self.num_frames if end_frame is None else int(end_frame)
        if not q < end <= self.num_frames:
            raise InputError(f"end_frame: expected in ({q}, {self.num_frames}], got {end_frame}")
        uv = np.asarray(uv_pixels, float)
        depth = sample_depth_at(self.depth[q], uv).astype(np.float64)
        labels = sample_depth_at(self.labels[q].astype(np.float64), uv).astype(int)
        has_surface = depth > 0
        far = np.where(has_surface, depth, float(self.depth[q].max() or 1.0))
        p_world = geometry.transform_points(self.T_world_cam[q], geometry.unproject(uv, far, self.K[q]))
        n, steps = len(uv), end - q
        out = np.repeat(p_world[:, None], steps, axis=1)
        bodies = np.full(n, -1, int)
        is_geom = has_surface & (labels >= 0) & (labels < self.ngeom)
        bodies[is_geom] = self.geom_bodyid[labels[is_geom]]
        for b in np.unique(bodies[bodies > 0]):
            idx = np.nonzero(bodies == b)[0]
            R_q = geometry.quat_to_matrix(self.body_xquat[q, b])
            local = (p_world[idx] - self.body_xpos[q, b]) @ R_q  # R_q^T (p - x)
            R_t = geometry.quat_to_matrix(self.body_xquat[q:end, b])  # (T', 3, 3)
            out[idx] = np.einsum("tij,nj->nti", R_t, local) + self.body_xpos[q:end, b][None]
        is_flex = has_surface & (labels >= self.ngeom)
        for f in np.unique(labels[is_flex]) - self.ngeom:
            idx = np.nonzero(is_flex & (labels == self.ngeom + f))[0]
            out[idx] = self._track_flex(int(f), q, end, p_world[idx])
        return TrackedPoints(out, has_surface, bodies, labels)

    def _track_flex(self, flex: int, q: int, end: int, points: np.ndarray) -> np.ndarray:
        adr = self.flex_vertadr[flex]
        tri = self.flex_elem[flex] + adr
        verts_q = self.flexvert_xpos[q]
        a, b, c = verts_q[tri[:, 0]], verts_q[tri[:, 1]], verts_q[tri[:, 2]]
        best, weights, offset = _closest_on_triangles(points, a, b, c)
        v = self.flexvert_xpos[q:end]  # (T', V, 3)
        ta, tb, tc = (v[:, tri[best, k]] for k in range(3))  # (T', M, 3)
        normal = np.cross(tb - ta, tc - ta)
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
        pos = weights[None, :, 0:1] * ta + weights[None, :, 1:2] * tb + weights[None, :, 2:3] * tc
        pos += offset[None, :, None] * normal
        return pos.transpose(1, 0, 2)

    def visibility(self, points_world: np.ndarray, start_frame: int) -> np.ndarray:
        """(N, T') depth-test visibility of world trajectories (N, T', 3) starting at ``start_frame``."""
        n, steps, _ = points_world.shape
        vis = np.zeros((n, steps), bool)
        w, h = self.image_size
        for k in range(steps):
            t = start_frame + k
            p_cam = geometry.transform_points(
                geometry.invert_transform(self.T_world_cam[t]), points_world[:, k]
            )
            z = p_cam[:, 2]
            front = z > 1e-6
            uv = geometry.project(np.where(front[:, None], p_cam, 1.0), self.K[t])
            inside = (
                front & (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
            )
            d = sample_depth_at(self.depth[t], uv)
            tol = np.maximum(VISIBILITY_TOL_M, VISIBILITY_TOL_REL * z)
            vis[:, k] = inside & (d > 0) & (np.abs(d - z) < tol)
        return vis

    def trace(
        self,
        query_frame: int,
        grid_size: int = TraceSpec.grid_size,
        horizon: int = TraceSpec.horizon,
        retarget: bool = True,
        end_frame: int | None = None,
        uv_pixels: np.ndarray | None = None,
    ) -> Trace:
        """The ground-truth :class:`Trace` of ``query_frame`` (query grid of ``grid_size``², L = ``horizon``).

        retarget=True: the whole future up to ``end_frame`` is speed-retargeted to L steps (what TraceForge
        produces). retarget=False: the next L frames as they are, padded (and masked) past the end.
        """
        q = self._check_frame(query_frame)
        w, h = self.image_size
        uv = query_grid(w, h, grid_size) if uv_pixels is None else np.asarray(uv_pixels, float)
        tracked = self.track(q, uv, end_frame)
        pts = tracked.points_world
        vis = self.visibility(pts, q)
        vis[:, 0] &= tracked.has_surface
        uvz = geometry.world_to_reference_uvz(pts, self.T_world_cam[q], self.K[q])
        end = q + pts.shape[1]
        meta = TraceMeta(
            image_size=(w, h),
            K=self.K[q].copy(),
            query_frame=q,
            source="sim",
            episode=self.episode,
            embodiment=self.embodiment,
            T_world_cam=self.T_world_cam[q:end].copy(),
            extra={"task": self.task, "end_frame": end, "ground_truth": True},
        )
        spec = TraceSpec(grid_size=grid_size, horizon=horizon)
        if retarget:
            raw = Trace.from_pixels(uvz[..., :2], uvz[..., 2], meta, visible=vis)
            return raw.retargeted(spec)
        steps = spec.num_steps
        take = min(steps, pts.shape[1])
        pad = steps - take
        uvz = np.concatenate([uvz[:, :take], np.repeat(uvz[:, take - 1 : take], pad, axis=1)], axis=1)
        vis = np.concatenate([vis[:, :take], np.repeat(vis[:, take - 1 : take], pad, axis=1)], axis=1)
        valid = np.arange(steps) < take
        return Trace.from_pixels(uvz[..., :2], uvz[..., 2], meta, valid=valid, visible=vis)

    def _check_frame(self, frame: int) -> int:
        if not 0 <= int(frame) < self.num_frames:
            raise InputError(f"query_frame: expected 0 <= frame < {self.num_frames}, got {frame}")
        return int(frame)


@dataclass
class TrackedPoints:
    """points_world (N, T', 3); has_surface (N,) depth > 0 at the query pixel; body (N,) body id (-1: none
    or cloth); label (N,) segmentation label at the query pixel."""

    points_world: np.ndarray
    has_surface: np.ndarray
    body: np.ndarray
    label: np.ndarray


def episode_ground_truth(
    episode_dir: str | Path,
    query_frame: int,
    grid_size: int = TraceSpec.grid_size,
    horizon: int = TraceSpec.horizon,
    retarget: bool = True,
    end_frame: int | None = None,
    uv_pixels: np.ndarray | None = None,
) -> Trace:
    """The exact ground-truth :class:`Trace` of a saved simulated episode for ``query_frame``.

    See :meth:`SimGroundTruth.trace`. ``end_frame`` (exclusive) limits the future, e.g. to an event's end;
    ``uv_pixels`` (N, 2) replaces the query grid with any pixels of the query frame.
    """
    gt = SimGroundTruth.load(episode_dir)
    return gt.trace(query_frame, grid_size, horizon, retarget, end_frame, uv_pixels)


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """For points (M, 3) and triangles (E, 3) each: index of the nearest triangle, barycentric (M, 3) of the
    in-plane projection (clamped to the triangle), and signed normal offset (M,)."""
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    ap = p[:, None] - a[None]  # (M, E, 3)
    h = np.einsum("mej,ej->me", ap, n)
    proj = ap - h[..., None] * n[None]
    d00, d01, d11 = (ab * ab).sum(-1), (ab * ac).sum(-1), (ac * ac).sum(-1)
    d20, d21 = np.einsum("mej,ej->me", proj, ab), np.einsum("mej,ej->me", proj, ac)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-18)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - v - w, v, w], -1).clip(0.0, None)
    bary /= bary.sum(-1, keepdims=True)
    closest = bary[..., 0:1] * a[None] + bary[..., 1:2] * b[None] + bary[..., 2:3] * c[None]
    dist = np.linalg.norm(p[:, None] - closest, axis=-1)
    best = dist.argmin(axis=1)
    rows = np.arange(len(p))
    return best, bary[rows, best], h[rows, best]
