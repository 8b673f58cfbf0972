"""Simple trace predictors every learned number is compared against, fitted on the training set.

- ``zero_motion``: every point stays at its query position (:func:`tracegen.bench.metrics.zero_motion`);
- ``mean_trace``: every point moves by the training set's mean displacement of that grid point;
- ``nearest``: the displacements of the training sample whose image (RGB, and depth where both have
  it, at ``thumb_size`` pixels) is nearest in L2, applied to the query points (retrieval).

All three start from the ground truth's step 0 (the query grid and its depth), as the model does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from tracegen.bench.metrics import zero_motion
from tracegen.errors import InputError
from tracegen.trace import TraceSpec

BASELINES = ("zero_motion", "mean_trace", "nearest")


def thumbnails(image: torch.Tensor, depth: torch.Tensor, has_depth: torch.Tensor, size: int) -> torch.Tensor:
    """(B, 3, H, W) [0, 1] + (B, 1, H, W) m -> (B, 4 size²) features: area-averaged RGB and depth."""
    rgb = F.adaptive_avg_pool2d(image.float(), size)
    d = F.adaptive_avg_pool2d(depth.float(), size) * has_depth.float().view(-1, 1, 1, 1)
    return torch.cat([rgb.flatten(1), d.flatten(1)], dim=1)


@dataclass
class TrainingSetBaselines:
    """Baselines fitted on (up to ``max_samples`` of) a training set; see the module docstring.

    thumbs: (M, 4 s²) image features; displacements: (M, N, L+1, 3) uvz - uvz[:, :, :1] with the last
    valid step repeated past the end; weights: (N, L+1, 1) counts behind the mean trace.
    """

    thumb_size: int = 16
    thumbs: torch.Tensor = field(default_factory=lambda: torch.zeros(0))
    displacements: torch.Tensor = field(default_factory=lambda: torch.zeros(0))
    has_depth: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.bool))
    mean_displacement: torch.Tensor = field(default_factory=lambda: torch.zeros(0))

    @classmethod
    def fit(cls, dataset, max_samples: int = 2000, thumb_size: int = 16) -> TrainingSetBaselines:
        """Read ``dataset[i]`` for up to ``max_samples`` evenly spaced i (no augmentation)."""
        n = len(dataset)
        if n == 0:
            raise InputError("baselines: the training set is empty")
        picks = sorted({int(i) for i in np.linspace(0, n - 1, min(n, max_samples))})
        thumbs, disps, depth_flags = [], [], []
        total = None
        count = None
        for i in picks:
            item = dataset[i]
            uvz, valid = item["uvz"].float(), item["valid"].bool()
            disp = uvz - uvz[:, :1]
            last = int(valid.long().sum()) - 1
            if last >= 0:
                disp[:, last + 1 :] = disp[:, last : last + 1]
            thumbs.append(
                thumbnails(item["image"][None], item["depth"][None], item["has_depth"][None], thumb_size)[0]
            )
            disps.append(disp)
            depth_flags.append(bool(item["has_depth"]))
            w = valid.float().view(1, -1, 1).expand_as(disp).clone()
            if not bool(item["has_depth"]):
                w[..., 2] = 0
            total = disp * w if total is None else total + disp * w
            count = w if count is None else count + w
        mean = total / count.clamp_min(1.0)
        return cls(
            thumb_size=thumb_size,
            thumbs=torch.stack(thumbs),
            displacements=torch.stack(disps),
            has_depth=torch.tensor(depth_flags),
            mean_displacement=mean,
        )

    def predict(self, batch: dict, kind: str) -> torch.Tensor:
        """Absolute traces (B, N, L+1, 3) of baseline ``kind`` for a training-format batch."""
        gt = batch["uvz"].float().cpu()
        start = gt[:, :, :1]
        if kind == "zero_motion":
            return zero_motion(gt)
        if kind == "mean_trace":
            return start + self.mean_displacement[None]
        if kind == "nearest":
            query = thumbnails(
                batch["image"].cpu(), batch["depth"].cpu(), batch["has_depth"].cpu(), self.thumb_size
            )
            # depth features count only where both sides have depth; RGB always
            rgb_part = 3 * self.thumb_size**2
            d_rgb = torch.cdist(query[:, :rgb_part], self.thumbs[:, :rgb_part]) ** 2
            d_depth = torch.cdist(query[:, rgb_part:], self.thumbs[:, rgb_part:]) ** 2
            both = batch["has_depth"].cpu().bool()[:, None] & self.has_depth[None]
            index = (d_rgb + torch.where(both, d_depth, torch.zeros_like(d_depth))).argmin(dim=1)
            return start + self.displacements[index]
        raise InputError(f"baseline {kind!r}: unknown (known: {', '.join(BASELINES)})")


class BaselinePredictor:
    """A baseline as a closed-loop trace source (``tracegen.control.policy.TracePredictor``): the
    observation's query grid and depth there, moved by the baseline's displacements."""

    def __init__(
        self, baselines: TrainingSetBaselines, kind: str, grid_size: int = TraceSpec.grid_size
    ) -> None:
        if kind not in BASELINES:
            raise InputError(f"baseline {kind!r}: unknown (known: {', '.join(BASELINES)})")
        self.baselines, self.kind, self.grid_size = baselines, kind, grid_size
        self.name = kind

    def reset(self, env) -> None:
        return None

    def predict(self, observation):
        from tracegen.model.preprocessing import grid_fractions, sample_grid_depth
        from tracegen.trace import Trace, TraceMeta

        rgb = np.asarray(observation.rgb)
        h, w = rgb.shape[:2]
        image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0
        has_depth = observation.depth is not None
        depth = (
            torch.from_numpy(np.nan_to_num(np.asarray(observation.depth, np.float32)))[None, None]
            if has_depth
            else torch.zeros(1, 1, h, w)
        )
        uv = grid_fractions(h, w, self.grid_size)
        z = sample_grid_depth(depth, self.grid_size)[0]
        valid_z = z[z > 0]
        z = torch.where(z > 0, z, valid_z.median() if valid_z.numel() else torch.ones(()))
        start = torch.cat([uv, z[:, None]], dim=-1)  # (N, 3)
        steps = self.baselines.displacements.shape[2]
        uvz = start[None, :, None].expand(1, -1, steps, 3).contiguous()
        batch = {"uvz": uvz, "image": image, "depth": depth, "has_depth": torch.tensor([has_depth])}
        pred = self.baselines.predict(batch, self.kind)[0].numpy().astype(np.float64)
        if not has_depth:
            pred[..., 2] = 0.0
        else:
            pred[..., 2] = np.maximum(pred[..., 2], 1e-3)
        n, length = pred.shape[:2]
        meta = TraceMeta(
            image_size=(w, h),
            K=None if observation.K is None else np.asarray(observation.K, np.float64),
            source=f"tracegen.bench.baselines.{self.kind}",
            extra={"instruction": observation.instruction},
        )
        return Trace(pred, np.ones(length, bool), np.ones((n, length), bool), has_depth, meta)


__all__ = ["BASELINES", "BaselinePredictor", "TrainingSetBaselines", "thumbnails"]
