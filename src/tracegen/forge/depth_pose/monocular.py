"""Learned monocular depth for RGB-only video through ``transformers`` (Depth Anything V2 and kin).

Any ``AutoModelForDepthEstimation`` checkpoint loads by Hugging Face id or local folder; metric
models (``depth_estimation_type == "metric"``) predict metres. Pre-processing is done in torch
(resize so the longer side is ``input_side``, both sides multiples of the patch size, ImageNet
normalisation), since torchvision-based image processors are unavailable here.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tracegen.errors import BackendUnavailableError, ConfigError
from tracegen.forge.config import MonocularConfig

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_PATCH = 14


class MonocularDepth:
    """Depth in metres (T, H, W) float32 from RGB frames (T, H, W, 3) uint8."""

    def __init__(self, config: MonocularConfig) -> None:
        import torch
        from transformers import AutoModelForDepthEstimation

        self.config = config
        local = Path(config.model).is_dir()
        offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false")
        try:
            self.model = AutoModelForDepthEstimation.from_pretrained(
                config.model, local_files_only=local or offline
            ).to(config.device)
        except (OSError, ValueError) as err:
            raise BackendUnavailableError(
                f"monocular depth model {config.model!r} cannot be loaded ({str(err).splitlines()[0][:99]});"
                " "
                "download it (huggingface-cli download ID) or pass depth_pose.monocular.model=LOCAL_FOLDER"
            ) from None
        self.model.eval()
        kind = getattr(self.model.config, "depth_estimation_type", "metric")
        if config.metric and kind != "metric":
            raise ConfigError(
                f"monocular depth model {config.model!r} predicts {kind} depth, not metres; use a metric "
                "model (e.g. depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf) "
                "or depth_pose.monocular.metric=false"
            )
        backbone = getattr(self.model.config, "backbone_config", None)
        self.patch = int(getattr(backbone, "patch_size", DEFAULT_PATCH) or DEFAULT_PATCH)
        self.torch = torch

    def input_size(self, width: int, height: int) -> tuple[int, int]:
        """Network input (W', H'): longer side ``input_side``, both multiples of the patch size."""
        scale = self.config.input_side / max(width, height)
        w = max(self.patch, round(width * scale / self.patch) * self.patch)
        h = max(self.patch, round(height * scale / self.patch) * self.patch)
        return int(w), int(h)

    def predict(self, frames: np.ndarray) -> np.ndarray:
        torch = self.torch
        frames = np.asarray(frames)
        t_len, h, w = frames.shape[:3]
        in_w, in_h = self.input_size(w, h)
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        out = np.zeros((t_len, h, w), np.float32)
        with torch.no_grad():
            for start in range(0, t_len, self.config.batch_size):
                batch = (
                    torch.from_numpy(frames[start : start + self.config.batch_size])
                    .permute(0, 3, 1, 2)
                    .float()
                    / 255.0
                )
                batch = torch.nn.functional.interpolate(
                    batch, size=(in_h, in_w), mode="bicubic", align_corners=False
                )
                batch = ((batch.clamp(0, 1) - mean) / std).to(self.config.device)
                pred = self.model(pixel_values=batch).predicted_depth
                if pred.ndim == 3:
                    pred = pred[:, None]
                pred = torch.nn.functional.interpolate(
                    pred.float(), size=(h, w), mode="bilinear", align_corners=False
                )
                out[start : start + len(pred)] = pred[:, 0].clamp_min(0).cpu().numpy()
        return out
