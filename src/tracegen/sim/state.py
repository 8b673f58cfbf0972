"""Pieces of the ``sim/state.npz`` / ``sim/scene.json`` layout shared by the episode writer
(:mod:`tracegen.sim.episode`) and the ground truth (:mod:`tracegen.sim.ground_truth`): the rendered depth's
delta encoding and the flex (cloth) topology. Neither of those modules imports the other.
"""

from __future__ import annotations

import numpy as np

SIM_DEPTH_UNIT_M = 1e-4  # ground-truth depth resolution; 16 bits reach 6.55 m (> RenderConfig.zfar_m)


def encode_sim_depth(depth_m: np.ndarray) -> np.ndarray:
    """(T, H, W) float metres -> int32 frame-to-frame differences of 0.1 mm steps (compresses ~30x)."""
    steps = np.rint(np.asarray(depth_m, np.float64) / SIM_DEPTH_UNIT_M).astype(np.int32)
    return np.diff(steps, axis=0, prepend=np.zeros_like(steps[:1]))


def load_sim_depth(state) -> np.ndarray:
    """The (T, H, W) float32 ground-truth depth in metres from an opened ``sim/state.npz``."""
    unit = float(state["sim_depth_unit_m"])
    return (np.cumsum(state["depth_delta"], axis=0, dtype=np.int64) * unit).astype(np.float32)


def flex_topology(model) -> dict[str, list]:
    """Per flex: first vertex index and triangles (E, 3) of flex-local vertex ids (2D flexes)."""
    vertadr, elems = [], []
    for f in range(model.nflex):
        dim = int(model.flex_dim[f])
        adr, num = int(model.flex_elemdataadr[f]), int(model.flex_elemnum[f])
        data = model.flex_elem[adr : adr + num * (dim + 1)].reshape(num, dim + 1)
        vertadr.append(int(model.flex_vertadr[f]))
        elems.append(data[:, :3] if dim >= 2 else np.zeros((0, 3), int))
    return {"flex_vertadr": vertadr, "flex_elem": elems}
