"""Geometry, once: OpenCV pinhole projection, intrinsics scaling, rigid transforms named by their frames,
and rotations (rotation vector <-> matrix, wxyz quaternions, yaw helpers, Kabsch rigid fits).

Conventions (docs/design.md §2): OpenCV cameras (x right, y down, z forward); pixel
(u, v) = (fx X/Z + cx, fy Y/Z + cy); lengths in metres. A transform ``T_a_b`` is a (4, 4) matrix
that maps coordinates in frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``).

The camera and transform functions take numpy arrays or torch tensors and return the same kind;
leading batch dimensions broadcast. The rotation helpers (bottom of the module) are numpy only.
Quaternions are (w, x, y, z) like MuJoCo's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from tracegen.errors import InputError

try:  # torch is a core dependency, but geometry stays importable without it.
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]

Array = TypeVar("Array", np.ndarray, "torch.Tensor")

SINGULAR_TOLERANCE = 1e-9
"""Determinants (and focal lengths) with magnitude below this count as singular."""


def _is_torch(x: Any) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _shape(x: Any) -> tuple[int, ...]:
    return tuple(x.shape)


def _check_last(x: Any, size: int, name: str) -> None:
    if not hasattr(x, "shape") or len(x.shape) == 0 or x.shape[-1] != size:
        raise InputError(
            f"{name}: expected shape (..., {size}), got {_shape(x) if hasattr(x, 'shape') else x!r}"
        )


def _check_matrix(x: Any, rows: int, cols: int, name: str) -> None:
    if not hasattr(x, "shape") or len(x.shape) < 2 or tuple(x.shape[-2:]) != (rows, cols):
        got = _shape(x) if hasattr(x, "shape") else type(x).__name__
        raise InputError(f"{name}: expected shape (..., {rows}, {cols}), got {got}")


def _all_finite(x: Any) -> bool:
    return bool(torch.isfinite(x).all()) if _is_torch(x) else bool(np.isfinite(x).all())


def check_intrinsics(K: Array, name: str = "K") -> None:
    """Raise :class:`InputError` unless ``K`` is (..., 3, 3), finite, with positive focal lengths."""
    _check_matrix(K, 3, 3, name)
    if not _all_finite(K):
        raise InputError(f"{name}: intrinsics contain NaN or inf")
    fx, fy = K[..., 0, 0], K[..., 1, 1]
    if bool((fx <= SINGULAR_TOLERANCE).any()) or bool((fy <= SINGULAR_TOLERANCE).any()):
        raise InputError(f"{name}: focal lengths must be positive (fx, fy > 0); the matrix is singular")


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The (3, 3) float64 pinhole matrix from focal lengths and principal point (pixels)."""
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
    check_intrinsics(K)
    return K


def intrinsics_from_fov(width: int, height: int, fovy_rad: float) -> np.ndarray:
    """Pinhole K for an image of ``width`` x ``height`` pixels with vertical field of view ``fovy_rad``.

    Square pixels, principal point at the image centre ((W-1)/2, (H-1)/2) in OpenCV's convention
    of pixel centres at integer coordinates.
    """
    check_image_size(width, height)
    if not 0.0 < fovy_rad < np.pi:
        raise InputError(f"fovy_rad: expected a value in (0, pi), got {fovy_rad}")
    f = 0.5 * height / np.tan(0.5 * fovy_rad)
    return intrinsics_matrix(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def check_image_size(width: int, height: int, name: str = "image size") -> None:
    """Raise :class:`InputError` unless width and height are positive integers."""
    if int(width) != width or int(height) != height or width <= 0 or height <= 0:
        raise InputError(f"{name}: expected positive integer (W, H), got ({width}, {height})")


def scale_intrinsics(K: Array, from_size: tuple[int, int], to_size: tuple[int, int]) -> Array:
    """Intrinsics of an image resized from ``from_size`` = (W, H) to ``to_size`` = (W', H').

    Uses the pixel-centre convention (OpenCV ``resize``): a pixel centre u maps to
    (u + 0.5) * W'/W - 0.5, so ``fx' = fx W'/W`` and ``cx' = (cx + 0.5) W'/W - 0.5``.
    """
    check_intrinsics(K)
    check_image_size(*from_size, name="from_size")
    check_image_size(*to_size, name="to_size")
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    out = K.clone() if _is_torch(K) else np.array(K, dtype=np.float64, copy=True)
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 0, 1] = K[..., 0, 1] * sx
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def project(points_cam: Array, K: Array, min_depth: float = 0.0) -> Array:
    """Camera-frame points (..., 3) in metres -> pixel coordinates (..., 2).

    Raises :class:`InputError` if any depth is NaN or not greater than ``min_depth``.
    """
    uvz = project_uvz(points_cam, K, min_depth=min_depth)
    return uvz[..., :2]


def project_uvz(points_cam: Array, K: Array, min_depth: float = 0.0) -> Array:
    """Camera-frame points (..., 3) -> (u, v, z): pixels and depth along the optical axis (metres)."""
    _check_last(points_cam, 3, "points_cam")
    check_intrinsics(K)
    z = points_cam[..., 2]
    bad = ~(z > min_depth)  # catches NaN as well as z <= min_depth
    if bool(bad.any()):
        count = int(bad.sum())
        raise InputError(f"points_cam: {count} point(s) have depth that is NaN or <= {min_depth} m")
    x = points_cam[..., 0] / z
    y = points_cam[..., 1] / z
    fx, fy, cx, cy, skew = _k_entries(K, len(points_cam.shape) - 1)
    u = fx * x + skew * y + cx
    v = fy * y + cy
    stack = torch.stack if _is_torch(points_cam) else np.stack
    return stack([u, v, z], -1)


def _k_entries(K: Any, ndim: int) -> tuple[Any, ...]:
    """fx, fy, cx, cy, skew of K (..., 3, 3), each right-padded to ``ndim`` dims.

    K's batch dims line up with the *leading* batch dims of the points, so K (B, 3, 3) applies one
    camera per row of points (B, N, 3).
    """
    out = []
    for i, j in ((0, 0), (1, 1), (0, 2), (1, 2), (0, 1)):
        a = K[..., i, j]
        while len(a.shape) < ndim:
            a = a[..., None]
        out.append(a)
    return tuple(out)


def unproject(uv: Array, depth: Array, K: Array) -> Array:
    """Pixels (..., 2) and depth (...) in metres -> camera-frame points (..., 3).

    Raises :class:`InputError` if any depth is NaN or not positive.
    """
    _check_last(uv, 2, "uv")
    check_intrinsics(K)
    if tuple(depth.shape) != tuple(uv.shape[:-1]):
        raise InputError(f"depth: expected shape {tuple(uv.shape[:-1])} to match uv, got {_shape(depth)}")
    bad = ~(depth > 0)
    if bool(bad.any()):
        raise InputError(f"depth: {int(bad.sum())} value(s) are NaN or <= 0 m; cannot unproject")
    fx, fy, cx, cy, skew = _k_entries(K, len(uv.shape) - 1)
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - skew * y) / fx
    stack = torch.stack if _is_torch(uv) else np.stack
    return stack([x * depth, y * depth, depth], -1)


def check_transform(T: Array, name: str = "T") -> None:
    """Raise :class:`InputError` unless ``T`` is a rigid transform: (..., 4, 4), finite, last row
    (0, 0, 0, 1), orthonormal rotation with det R = +1 (:func:`tracegen.validate.rigid_transform`)."""
    from tracegen.validate import rigid_transform

    _check_matrix(T, 4, 4, name)
    rigid_transform(T, name)


def make_transform(R: Array, t: Array) -> Array:
    """(…, 3, 3) rotation and (…, 3) translation -> (…, 4, 4) homogeneous transform."""
    _check_matrix(R, 3, 3, "R")
    _check_last(t, 3, "t")
    if _is_torch(R):
        batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        T = torch.zeros(*batch, 4, 4, dtype=R.dtype, device=R.device)
    else:
        batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        T = np.zeros((*batch, 4, 4), dtype=np.result_type(R, t, np.float64))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: Array) -> Array:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b`` (R^T, -R^T t), batched."""
    check_transform(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = R.transpose(-1, -2) if _is_torch(T) else np.swapaxes(R, -1, -2)
    return make_transform(Rt, -(Rt @ t[..., None])[..., 0])


def transform_points(T: Array, points: Array) -> Array:
    """Apply ``T_a_b`` (…, 4, 4) to points in frame b (…, 3) -> points in frame a (…, 3).

    ``T`` broadcasts against the points' leading dims; pass (4, 4) for one transform of many points
    or (T, 1, 4, 4) against (T, N, 3) for one transform per time step.
    """
    _check_matrix(T, 4, 4, "T")
    _check_last(points, 3, "points")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return (R @ points[..., None])[..., 0] + t


def world_to_reference_uvz(points_world: Array, T_world_refcam: Array, K_ref: Array) -> Array:
    """Project a whole track set into one reference camera: (..., 3) world points -> (..., 3) (u, v, z).

    This is TraceForge's camera-motion compensation: every time step of every track is expressed
    in the query (reference) frame's camera, so a static world point keeps a constant (u, v, z) no
    matter how the camera moved. ``T_world_refcam`` is that camera's pose (4, 4); u, v are pixels,
    z metres. Points behind the reference camera raise :class:`InputError`.
    """
    T_refcam_world = invert_transform(T_world_refcam)
    return project_uvz(transform_points(T_refcam_world, points_world), K_ref)


@dataclass(frozen=True)
class Pose:
    """A rigid transform that knows its frames: ``Pose(M, parent="world", child="cam")`` is ``T_world_cam``.

    ``pose_a_b @ pose_b_c`` gives ``T_a_c`` and refuses to compose mismatched frames, which is the
    commonest extrinsics bug in robot code. ``apply`` maps points from ``child`` to ``parent``.
    """

    matrix: np.ndarray
    parent: str
    child: str

    def __post_init__(self) -> None:
        matrix = np.asarray(self.matrix, dtype=np.float64)
        check_transform(matrix, name=self.name)
        if matrix.shape != (4, 4):
            raise InputError(f"{self.name}: a Pose holds one (4, 4) matrix, got {matrix.shape}")
        object.__setattr__(self, "matrix", matrix)

    @property
    def name(self) -> str:
        """``T_<parent>_<child>``."""
        return f"T_{self.parent}_{self.child}"

    @classmethod
    def identity(cls, parent: str, child: str) -> Pose:
        return cls(np.eye(4), parent, child)

    @classmethod
    def from_rt(cls, R: np.ndarray, t: np.ndarray, parent: str, child: str) -> Pose:
        return cls(make_transform(np.asarray(R, float), np.asarray(t, float)), parent, child)

    def inverse(self) -> Pose:
        return Pose(invert_transform(self.matrix), self.child, self.parent)

    def __matmul__(self, other: Pose) -> Pose:
        if not isinstance(other, Pose):
            return NotImplemented
        if self.child != other.parent:
            raise InputError(
                f"cannot compose {self.name} @ {other.name}: frame {self.child!r} != {other.parent!r}"
            )
        return Pose(self.matrix @ other.matrix, self.parent, other.child)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in ``child`` coordinates -> (..., 3) in ``parent`` coordinates."""
        return transform_points(self.matrix, np.asarray(points, dtype=np.float64))

    @property
    def rotation(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:3, 3]


# ---------------------------------------------------------------------------------------- rotations

SMALL_ANGLE = 1e-9
"""Rotation angles (rad) below this use the first-order formulas."""


def skew(w: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix ``[w]x``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (..., 3) (axis * angle, rad) -> (..., 3, 3)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    flat = rotvec.reshape(-1, 3)
    out = np.empty((len(flat), 3, 3))
    for i, w in enumerate(flat):
        theta = float(np.linalg.norm(w))
        if theta < SMALL_ANGLE:
            out[i] = np.eye(3) + skew(w)
            continue
        k = skew(w / theta)
        out[i] = np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)
    return out.reshape(*rotvec.shape[:-1], 3, 3)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> rotation vectors (..., 3), angle in [0, pi] (via the quaternion,
    accurate at every angle; at exactly pi either of the two equivalent vectors)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((len(flat), 3))
    for i, m in enumerate(flat):
        q = matrix_to_quat(m)
        if q[0] < 0:
            q = -q
        s = float(np.linalg.norm(q[1:]))
        out[i] = 2.0 * q[1:] / q[0] if s < SMALL_ANGLE else (2.0 * np.arctan2(s, q[0]) / s) * q[1:]
    return out.reshape(*R.shape[:-2], 3)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians of (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """wxyz quaternions (..., 4) (normalised here) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(quat, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> unit wxyz quaternion (4,) (Shepperd's method, as MuJoCo's mju_mat2Quat)."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = np.sqrt(trace + 1.0) * 2.0
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def yaw_quat(yaw: float) -> list[float]:
    """wxyz quaternion (as a list, for ``MjSpec``) of a rotation by ``yaw`` (rad) about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw`` (rad) about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_angle(R: np.ndarray) -> float:
    """Yaw (rad) of a rotation's x axis about z: ``atan2(R[1, 0], R[0, 0])`` ((3, 3) or (4, 4))."""
    R = np.asarray(R, dtype=np.float64)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def tcp_down_rotation(yaw: float) -> np.ndarray:
    """(3, 3) tool orientation pointing straight down (z = -world z), rotated by ``yaw`` about world z."""
    return yaw_matrix(yaw) @ np.diag([1.0, -1.0, -1.0])


def kabsch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Best rigid fit ``target ≈ R @ source + t`` of corresponding points, batched.

    source, target: (..., K, 3); weights: optional (..., K) non-negative. Returns R (..., 3, 3) and
    t (..., 3). Weighted least squares (Kabsch / Umeyama without scale); the reflection case is
    corrected so R is a proper rotation. Needs K >= 3 points that are not all collinear for a unique
    rotation.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.ndim < 2 or source.shape[-1] != 3 or source.shape != target.shape:
        raise InputError(
            f"kabsch: expected two (..., K, 3) arrays of the same shape, got {source.shape}, {target.shape}"
        )
    if source.shape[-2] < 3:
        raise InputError(f"kabsch: a rigid fit needs >= 3 points, got {source.shape[-2]}")
    if weights is None:
        cs = source.mean(axis=-2, keepdims=True)
        ct = target.mean(axis=-2, keepdims=True)
        H = np.swapaxes(source - cs, -1, -2) @ (target - ct)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != source.shape[:-1] or (w < 0).any() or (w.sum(axis=-1) <= 0).any():
            raise InputError("kabsch: weights must be (..., K) non-negative with a positive sum")
        w = (w / w.sum(axis=-1, keepdims=True))[..., None]
        cs = (w * source).sum(axis=-2, keepdims=True)
        ct = (w * target).sum(axis=-2, keepdims=True)
        H = np.swapaxes(source - cs, -1, -2) @ ((target - ct) * w)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = ct[..., 0, :] - (R @ cs[..., 0, :, None])[..., 0]
    return R, t
