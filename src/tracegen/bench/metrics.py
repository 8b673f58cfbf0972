"""Trace accuracy on **absolute** traces: ADE and FDE in pixels of a 256-px image and in cm.

Conventions (docs/design.md): ``uvz`` is (u/W, v/H, z metres) of the query camera. Errors are computed on the
L future steps (step 0 is the given query grid), over the points visible in the ground truth at that step,
and only over the ground truth's valid steps.

- ``ade_px`` / ``fde_px``: mean over (point, valid step) / over points at the last valid step of the 2D
  distance, with u and v scaled to a ``reference_px`` (256) image: d = 256 * |(du, dv)|.
- ``ade_cm`` / ``fde_cm``: the same in 3D camera coordinates (cm), only for samples with depth and known
  intrinsics (both traces are lifted with the ground truth's K and the original image size).
- ``*_moving``: the same restricted to points whose ground truth moves more than ``moving_threshold_px``
  (static background points otherwise dominate the average).
- ``static_drift_px``: over the other (static) points, the mean 2D distance (px at 256) of the
  *prediction* from its own step 0: how much a model moves what should stay still.
- With S samples per observation, ``mean`` averages the S errors, ``min`` keeps the best (minADE/minFDE).

:class:`TraceErrorAccumulator` keeps sums and counts so batches and DDP ranks can be combined exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from tracegen.errors import InputError

REFERENCE_PX = 256.0
METRIC_KEYS = (
    "ade_px",
    "fde_px",
    "ade_px_moving",
    "fde_px_moving",
    "fde_px_lead",
    "static_drift_px",
    "ade_cm",
    "fde_cm",
)


def lift_uvz(uvz: torch.Tensor, K: torch.Tensor, image_wh: torch.Tensor) -> torch.Tensor:
    """(B, ..., 3) uvz -> camera XYZ metres with per-sample K (B, 3, 3) and image size (B, 2) pixels."""
    extra = uvz.dim() - 2
    shape = (uvz.shape[0],) + (1,) * extra
    w, h = image_wh[:, 0].view(shape), image_wh[:, 1].view(shape)
    fx, fy = K[:, 0, 0].view(shape), K[:, 1, 1].view(shape)
    cx, cy = K[:, 0, 2].view(shape), K[:, 1, 2].view(shape)
    z = uvz[..., 2]
    x = (uvz[..., 0] * w - cx) / fx * z
    y = (uvz[..., 1] * h - cy) / fy * z
    return torch.stack([x, y, z], dim=-1)


@dataclass
class TraceErrorAccumulator:
    """Sums and counts of every metric, for ``mean`` over samples and ``min`` (best of S)."""

    reference_px: float = REFERENCE_PX
    moving_threshold_px: float = 5.0
    lead_fraction: float = 0.7
    sums: dict[str, float] = field(default_factory=dict)
    counts: dict[str, float] = field(default_factory=dict)

    def _add(self, name: str, errors: torch.Tensor, weights: torch.Tensor) -> None:
        """errors (B, S, N, L) or (B, S, N); weights like (B, 1, N, L); adds mean and min variants."""
        w = weights.to(errors.dtype)
        # per-sample-draw error of each observation: weighted mean over points (and steps)
        dims = tuple(range(2, errors.dim()))
        denom = w.sum(dim=dims)  # (B, 1)
        ok = denom[:, 0] > 0
        if not ok.any():
            return
        per_draw = (errors * w).sum(dim=dims) / denom.clamp_min(1e-12)  # (B, S)
        per_draw = per_draw[ok]
        for kind, value in (("mean", per_draw.mean(dim=1)), ("min", per_draw.min(dim=1).values)):
            key = f"{name}_{kind}" if kind == "min" else name
            self.sums[key] = self.sums.get(key, 0.0) + float(value.sum())
            self.counts[key] = self.counts.get(key, 0.0) + float(value.numel())

    @torch.no_grad()
    def update(
        self,
        pred_uvz: torch.Tensor,
        gt_uvz: torch.Tensor,
        valid: torch.Tensor,
        visible: torch.Tensor,
        has_depth: torch.Tensor,
        K: torch.Tensor | None = None,
        has_K: torch.Tensor | None = None,
        image_wh: torch.Tensor | None = None,
    ) -> None:
        """Add a batch.

        pred_uvz: (B, S, N, L+1, 3) or (B, N, L+1, 3) absolute traces; gt_uvz (B, N, L+1, 3);
        valid (B, L+1); visible (B, N, L+1); has_depth (B,); K (B, 3, 3) and image_wh (B, 2) of the original
        image for the cm metrics; has_K (B,) marks samples whose K is known.
        """
        if pred_uvz.dim() == 4:
            pred_uvz = pred_uvz[:, None]
        b, s, n, steps, _ = pred_uvz.shape
        if tuple(gt_uvz.shape) != (b, n, steps, 3):
            raise InputError(
                f"metrics: ground truth {tuple(gt_uvz.shape)} does not match prediction {(b, n, steps, 3)}"
            )
        pred = pred_uvz.double()[..., 1:, :]
        gt = gt_uvz.double()[:, None, :, 1:, :]
        valid_f = valid[:, 1:].bool()
        step_w = valid_f[:, None, None, :] & visible[:, None, :, 1:].bool()  # (B, 1, N, L)
        last = (valid_f.long().sum(dim=1) - 1).clamp_min(0)  # index into the L future steps
        has_future = valid_f.any(dim=1)
        idx = last.view(b, 1, 1, 1).expand(b, 1, n, 1)
        final_w = torch.gather(step_w.long(), 3, idx)[..., 0].bool() & has_future.view(b, 1, 1)  # (B, 1, N)

        def final(x: torch.Tensor) -> torch.Tensor:
            return torch.gather(x, 3, last.view(b, 1, 1, 1).expand(b, x.shape[1], n, 1))[..., 0]

        d_px = torch.linalg.vector_norm(
            (pred[..., :2] - gt[..., :2]) * self.reference_px, dim=-1
        )  # (B, S, N, L)
        self._add("ade_px", d_px, step_w)
        self._add("fde_px", final(d_px), final_w)

        gt_px = gt[..., :2] * self.reference_px
        displacement = torch.linalg.vector_norm(
            gt_px - gt_uvz.double()[:, None, :, :1, :2] * self.reference_px, dim=-1
        )
        moving = (displacement * step_w).amax(dim=-1, keepdim=True) > self.moving_threshold_px  # (B, 1, N, 1)
        self._add("ade_px_moving", d_px, step_w & moving)
        self._add("fde_px_moving", final(d_px), final_w & moving[..., 0])
        # the lead: moving points whose final displacement is at least `lead_fraction` of the largest —
        # the end-effector and what it carries, the points a controller follows
        end_disp = final(displacement)  # (B, 1, N)
        farthest = torch.where(moving[..., 0], end_disp, 0.0).amax(dim=-1, keepdim=True)
        lead = moving[..., 0] & (end_disp >= self.lead_fraction * farthest)
        self._add("fde_px_lead", final(d_px), final_w & lead)
        drift = torch.linalg.vector_norm(
            (pred[..., :2] - pred_uvz.double()[:, :, :, :1, :2]) * self.reference_px, dim=-1
        )
        self._add("static_drift_px", drift, step_w & ~moving)

        if K is not None and image_wh is not None:
            metric = has_depth.bool() & (
                has_K.bool() if has_K is not None else torch.ones_like(has_depth.bool())
            )
            if metric.any():
                k = K.double()
                wh = image_wh.double()
                p3 = lift_uvz(pred.reshape(b, s * n, steps - 1, 3), k, wh).reshape(b, s, n, steps - 1, 3)
                g3 = lift_uvz(gt[:, 0], k, wh)[:, None]
                d_cm = torch.linalg.vector_norm(p3 - g3, dim=-1) * 100.0
                m = metric.view(b, 1, 1, 1)
                self._add("ade_cm", d_cm, step_w & m)
                self._add("fde_cm", final(d_cm), final_w & m[..., 0])

    def merge_counts(self, other: TraceErrorAccumulator) -> None:
        for key, value in other.sums.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
            self.counts[key] = self.counts.get(key, 0.0) + other.counts[key]

    def keys(self) -> list[str]:
        names = []
        for base in METRIC_KEYS:
            names += [base, f"{base}_min"]
        return names

    def as_tensor(self) -> torch.Tensor:
        """(2, M) sums and counts in :meth:`keys` order (for an all-reduce)."""
        keys = self.keys()
        return torch.tensor(
            [[self.sums.get(k, 0.0) for k in keys], [self.counts.get(k, 0.0) for k in keys]],
            dtype=torch.float64,
        )

    def load_tensor(self, table: torch.Tensor) -> None:
        for i, key in enumerate(self.keys()):
            if table[1, i] > 0:
                self.sums[key] = float(table[0, i])
                self.counts[key] = float(table[1, i])

    def compute(self) -> dict[str, float]:
        """Mean of every metric that has at least one observation."""
        return {k: self.sums[k] / self.counts[k] for k in self.sums if self.counts.get(k, 0) > 0}


def zero_motion(gt_uvz: torch.Tensor) -> torch.Tensor:
    """The trivial baseline: every point stays at its query position (B, N, L+1, 3)."""
    return gt_uvz[:, :, :1].expand_as(gt_uvz).clone()
