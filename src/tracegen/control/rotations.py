"""Small SO(3) helpers in numpy: rotation vectors <-> matrices, angles, rigid fits (Kabsch)."""

from __future__ import annotations

import numpy as np

from tracegen.errors import InputError

SMALL_ANGLE = 1e-9


def skew(w: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix."""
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
    """(..., 3, 3) rotation matrices -> rotation vectors (..., 3), angle in [0, pi]."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((len(flat), 3))
    for i, m in enumerate(flat):
        cos = np.clip((np.trace(m) - 1.0) / 2.0, -1.0, 1.0)
        theta = float(np.arccos(cos))
        vee = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
        if theta < 1e-6:
            out[i] = 0.5 * vee
        elif np.pi - theta < 1e-4:
            # Near pi: axis from the symmetric part (R + I) / 2 = a a^T.
            sym = (m + np.eye(3)) / 2.0
            axis = sym[int(np.argmax(np.diag(sym)))]
            axis = axis / np.linalg.norm(axis)
            if vee @ axis < 0:
                axis = -axis
            out[i] = theta * axis
        else:
            out[i] = theta / (2.0 * np.sin(theta)) * vee
    return out.reshape(*R.shape[:-2], 3)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians of (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))


def kabsch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Best rigid fit ``target ≈ R @ source + t`` of corresponding points (K, 3) -> (R (3, 3), t (3,)).

    Weighted least squares (Kabsch / Umeyama without scale); the reflection case is corrected so R is
    a proper rotation. Needs K >= 3 points that are not all collinear for a unique rotation.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise InputError(
            f"kabsch: expected two (K, 3) arrays of the same shape, got {source.shape}, {target.shape}"
        )
    if len(source) < 3:
        raise InputError(f"kabsch: a rigid fit needs >= 3 points, got {len(source)}")
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(source),) or (w < 0).any() or w.sum() <= 0:
        raise InputError("kabsch: weights must be (K,) non-negative with a positive sum")
    w = w / w.sum()
    cs = w @ source
    ct = w @ target
    H = (source - cs).T @ ((target - ct) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = Vt.T @ D @ U.T
    return R, ct - R @ cs


def pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform from (3, 3) and (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T
