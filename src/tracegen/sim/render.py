"""Offscreen RGB, depth (metres) and segmentation rendering of the rig camera, shadows and reflections off."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.errors import BackendUnavailableError
from tracegen.sim.camera import CAMERA_NAME
from tracegen.sim.config import RenderConfig

BACKGROUND_LABEL = -1


@dataclass
class Frame:
    """One rendered view: rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 = none), labels (H, W) int32.

    labels: geom id for geoms, ``model.ngeom + flex id`` for flexes, -1 for background.
    """

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray


class SimRenderer:
    """Wraps ``mujoco.Renderer`` for the rig camera; call :meth:`close` (or use as a context manager)."""

    def __init__(self, model, config: RenderConfig) -> None:
        import mujoco

        self.config = config
        self.model = model
        try:
            self._renderer = mujoco.Renderer(model, height=config.height, width=config.width)
        except Exception as err:
            raise BackendUnavailableError(
                f"MuJoCo offscreen rendering failed ({err}); set MUJOCO_GL=egl (or osmesa with libosmesa6)"
            ) from err
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = config.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = config.reflections
        self._camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)

    def render(self, data, rgb: bool = True, depth: bool = True, labels: bool = True) -> Frame:
        """Render the requested images of the current state (skipped ones are empty arrays)."""
        import mujoco

        r = self._renderer
        h, w = self.config.height, self.config.width
        out_rgb = np.zeros((0, 0, 3), np.uint8)
        out_depth = np.zeros((0, 0), np.float32)
        out_labels = np.zeros((0, 0), np.int32)
        r.update_scene(data, camera=self._camera)
        if rgb:
            out_rgb = r.render().copy()
        if depth:
            r.enable_depth_rendering()
            out_depth = r.render().astype(np.float32)
            r.disable_depth_rendering()
            far = self.config.zfar_m * 0.999
            out_depth[(out_depth >= far) | ~np.isfinite(out_depth)] = 0.0
        if labels:
            r.enable_segmentation_rendering()
            seg = r.render()
            r.disable_segmentation_rendering()
            ids, types = seg[..., 0], seg[..., 1]
            out_labels = np.full((h, w), BACKGROUND_LABEL, np.int32)
            is_geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
            is_flex = (types == int(mujoco.mjtObj.mjOBJ_FLEX)) & (ids >= 0)
            out_labels[is_geom] = ids[is_geom]
            out_labels[is_flex] = self.model.ngeom + ids[is_flex]
        return Frame(out_rgb, out_depth, out_labels)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SimRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
