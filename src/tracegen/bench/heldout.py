"""Held-out trace accuracy of a model beside the baselines, and how much the model looks at the image.

:func:`evaluate_heldout` samples the model on every batch of a held-out dataset and reports, for the
model and each baseline of :mod:`tracegen.bench.baselines`, the metrics of
:class:`tracegen.bench.metrics.TraceErrorAccumulator`, plus

- ``sensitivity_px``: the mean 2D change (px at 256) of the model's prediction when each sample's image
  and depth are replaced by those of another sample of the batch (same instruction, same noise seed).
  A model that ignores the image scores 0; the ground truth's own change is ``gt_sensitivity_px``;
- ``goal_keypoint_px`` / ``start_keypoint_px`` (models with supervised keypoints): the mean 2D distance
  (px at 256) of keypoints 0 and 1 from where the moving points end and start;
- ``endpoint_px_moving`` (models with an end-point head): the mean 2D distance (px at 256) of each moving
  point's expected end from where its trace ends;
- ``goal_px`` / ``goal_start_px`` (models with a goal net): the mean 2D distance (px at 256) of its two
  places from where the lead (or, with its track, the end-effector) ends and starts;
- ``ee_ade_px`` / ``ee_fde_px`` / ``ee_fde_z_cm`` (models with an end-effector head, samples with the logged
  track): the mean 2D distance (px at 256) of the predicted end-effector track from the logged one over the
  valid steps and at the last, and the depth error there (cm).
"""

from __future__ import annotations

from typing import Any

import torch

from tracegen.bench.baselines import BASELINES, TrainingSetBaselines
from tracegen.bench.metrics import REFERENCE_PX, TraceErrorAccumulator

OBSERVATION_KEYS = ("image", "depth", "has_depth")


def swap_observations(batch: dict[str, Any]) -> dict[str, Any]:
    """The batch with image/depth/has_depth rolled by one sample (instructions and traces kept)."""
    out = dict(batch)
    for key in OBSERVATION_KEYS:
        out[key] = torch.roll(batch[key], shifts=1, dims=0)
    return out


def prediction_change_px(pred: torch.Tensor, swapped: torch.Tensor) -> torch.Tensor:
    """Per sample (B,): mean 2D distance (px at 256) between two predictions (B, S, N, L+1, 3)."""
    change = torch.linalg.vector_norm((swapped - pred)[..., 1:, :2].float(), dim=-1)
    return change.mean(dim=(1, 2, 3)) * REFERENCE_PX


def ground_truth_change_px(uvz: torch.Tensor) -> torch.Tensor:
    """Per sample (B,): the same for the ground truths' displacements (B, N, L+1, 3) under the swap of
    :func:`swap_observations` (what a model that copies the right trace would score)."""
    disp = (uvz[..., 1:, :2] - uvz[..., :1, :2]).float()
    change = torch.linalg.vector_norm(torch.roll(disp, 1, 0) - disp, dim=-1)
    return change.mean(dim=(1, 2)) * REFERENCE_PX


def _update(acc: TraceErrorAccumulator, pred: torch.Tensor, batch: dict[str, Any]) -> None:
    acc.update(
        pred.float().cpu(),
        batch["uvz"].cpu(),
        batch["valid"].cpu(),
        batch["visible"].cpu(),
        batch["has_depth"].cpu(),
        batch["K"].cpu(),
        batch["has_K"].cpu(),
        batch["image_wh"].cpu(),
    )


@torch.no_grad()
def evaluate_heldout(
    model: Any,
    dataset: Any,
    baselines: TrainingSetBaselines | None = None,
    batch_size: int = 8,
    num_samples: int = 1,
    steps: int = 10,
    solver: str = "heun",
    seed: int = 0,
    max_batches: int = 0,
    moving_threshold_px: float = 5.0,
) -> dict[str, dict[str, float]]:
    """{"tracegen": metrics, "<baseline>": metrics, ...}; the model's entry also has ``sensitivity_px``
    and ``gt_sensitivity_px``. ``dataset[i]`` items as :class:`tracegen.train.datasets.TraceDataset`."""
    from tracegen.train.datasets import collate

    accs = {"tracegen": TraceErrorAccumulator(moving_threshold_px=moving_threshold_px)}
    kinds = BASELINES if baselines is not None else ("zero_motion",)
    for kind in kinds:
        accs[kind] = TraceErrorAccumulator(moving_threshold_px=moving_threshold_px)
    fallback = TrainingSetBaselines()
    sens_sum, gt_sens_sum, sens_n = 0.0, 0.0, 0
    supervised = getattr(getattr(getattr(model, "config", None), "fusion", None), "keypoint_supervision", 0)
    kp_sum, kp_n = torch.zeros(2, dtype=torch.float64), 0
    has_ends = getattr(model, "endpoint_head", None) is not None
    end_sum, end_n = 0.0, 0
    has_goal = getattr(model, "goal_net", None) is not None
    goal_sum, goal_n = torch.zeros(2, dtype=torch.float64), 0
    ee_sum, ee_n = torch.zeros(3, dtype=torch.float64), 0
    was_training = model.training
    model.eval()
    try:
        for start in range(0, len(dataset), batch_size):
            index = start // batch_size
            if max_batches and index >= max_batches:
                break
            batch = collate([dataset[i] for i in range(start, min(start + batch_size, len(dataset)))])
            pred = model.sample(batch, num_samples=num_samples, steps=steps, solver=solver, seed=seed + index)
            _update(accs["tracegen"], pred, batch)
            located = model.locate(batch) if (supervised or has_ends or has_goal) else None
            if has_goal:
                places, has = model.keypoint_places(batch, "lead")
                dist = (
                    torch.linalg.vector_norm(located.places.positions[:, :2] - places, dim=-1)[has]
                    * REFERENCE_PX
                )
                goal_sum += dist.sum(0).double().cpu()
                goal_n += int(has.sum())
            if located is not None and located.ee_track is not None and "has_ee" in batch:
                ee_sum, ee_n = _ee_errors(located.ee_track, batch, ee_sum, ee_n)
            if has_ends:
                ends, moving = model.trace_ends(batch)
                dist = torch.linalg.vector_norm(located.endpoints.positions - ends, dim=-1)[moving]
                end_sum += float(dist.sum()) * REFERENCE_PX
                end_n += int(moving.sum())
            if supervised:
                places, has = model.keypoint_places(batch)
                found = located.keypoints.positions[:, :2]
                dist = torch.linalg.vector_norm(found - places, dim=-1)[has] * REFERENCE_PX  # (B', 2)
                kp_sum += dist.sum(0).double().cpu()
                kp_n += int(has.sum())
            for kind in kinds:
                _update(accs[kind], (baselines or fallback).predict(batch, kind), batch)
            if len(batch["sample_id"]) > 1:
                swapped = model.sample(
                    swap_observations(batch),
                    num_samples=num_samples,
                    steps=steps,
                    solver=solver,
                    seed=seed + index,
                )
                sens_sum += float(prediction_change_px(pred, swapped).sum())
                gt_sens_sum += float(ground_truth_change_px(batch["uvz"]).sum())
                sens_n += pred.shape[0]
    finally:
        model.train(was_training)
    out = {name: acc.compute() for name, acc in accs.items()}
    if sens_n:
        out["tracegen"]["sensitivity_px"] = sens_sum / sens_n
        out["tracegen"]["gt_sensitivity_px"] = gt_sens_sum / sens_n
    if end_n:
        out["tracegen"]["endpoint_px_moving"] = end_sum / end_n
    if kp_n:
        out["tracegen"]["goal_keypoint_px"] = float(kp_sum[0]) / kp_n
        out["tracegen"]["start_keypoint_px"] = float(kp_sum[1]) / kp_n
    if goal_n:
        out["tracegen"]["goal_px"] = float(goal_sum[0]) / goal_n
        out["tracegen"]["goal_start_px"] = float(goal_sum[1]) / goal_n
    if ee_n:
        out["tracegen"]["ee_ade_px"] = float(ee_sum[0]) / ee_n
        out["tracegen"]["ee_fde_px"] = float(ee_sum[1]) / ee_n
        out["tracegen"]["ee_fde_z_cm"] = float(ee_sum[2]) / ee_n
    return out


def _ee_errors(
    track: torch.Tensor, batch: dict[str, Any], total: torch.Tensor, count: int
) -> tuple[torch.Tensor, int]:
    """Add the samples' (2D mean over valid steps, 2D at the last valid step, |dz| cm there) errors of the
    predicted end-effector track (B, L+1, 3) against the logged one."""
    has = batch["has_ee"].bool()
    if not bool(has.any()):
        return total, count
    truth = batch["ee_uvz"].float()
    valid = batch["valid"].bool()
    d2 = torch.linalg.vector_norm(track[..., :2].float().cpu() - truth[..., :2], dim=-1) * REFERENCE_PX
    ade = (d2 * valid).sum(1) / valid.sum(1).clamp_min(1)
    last = valid.long().cumsum(1).argmax(1)
    rows = torch.arange(len(last))
    fde = d2[rows, last]
    dz = (track[rows, last, 2].float().cpu() - truth[rows, last, 2]).abs() * 100.0
    errors = torch.stack([ade, fde, dz], dim=1)[has]
    return total + errors.sum(0).double(), count + int(has.sum())


__all__ = ["evaluate_heldout", "ground_truth_change_px", "prediction_change_px", "swap_observations"]
