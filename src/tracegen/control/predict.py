"""``tracegen predict`` as a library: checkpoint + RGB(-D) + instruction -> traces, pictures, a summary.

:func:`load_observation` reads and checks every input before anything runs; :func:`predict_traces`
samples several traces; :func:`sample_disagreement` says how much they disagree; :func:`write_prediction`
writes ``trace.npz`` (the medoid sample), ``samples/sample_XX.npz``, ``overlay.png`` (the medoid on the
image, coloured by time, moving points emphasised), ``overlay_samples.png`` (all samples), ``trace3d.png``
and ``summary.json`` -- into a temporary folder that is renamed into place, so a failure leaves nothing.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.control.inputs import check_depth_matches, read_depth, read_intrinsics, read_rgb
from tracegen.control.policy import medoid
from tracegen.errors import InputError
from tracegen.io import make_temp_dir
from tracegen.trace import Trace
from tracegen.validate import PLAUSIBLE_DEPTH_M, depth_plausible, intrinsics_for_image

MOVING_THRESHOLD_PX = 3.0


@dataclass(frozen=True)
class Observation:
    """One query: rgb (H, W, 3) uint8, depth (H, W) metres or None, K (3, 3) or None, instruction."""

    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray | None
    instruction: str


def load_observation(
    rgb: str | Path,
    instruction: str,
    depth: str | Path | None = None,
    depth_unit: str | float | None = None,
    intrinsics: str | Path | None = None,
    depth_range_m: tuple[float, float] = PLAUSIBLE_DEPTH_M,
) -> Observation:
    """Read and check the inputs (K is required with depth: a 3D trace is meaningless without it).

    The depth map's median must lie in ``depth_range_m`` (a wrong unit otherwise); K must fit the image.
    """
    if not isinstance(instruction, str) or not instruction.strip():
        raise InputError("instruction: must be a non-empty string")
    try:
        instruction.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"instruction {instruction!r}: not valid UTF-8 text") from None
    image = read_rgb(rgb)
    h, w = image.shape[:2]
    depth_m = None
    if depth is not None:
        depth_m = read_depth(depth, depth_unit)
        check_depth_matches(depth_m, w, h, name=str(depth))
        depth_plausible(depth_m, f"{depth} (unit {depth_unit})", depth_range_m)
        if intrinsics is None:
            raise InputError("missing K: a depth map needs the camera intrinsics (--K K.json)")
    elif depth_unit is not None:
        raise InputError("--depth-unit given without --depth")
    K = read_intrinsics(intrinsics) if intrinsics is not None else None
    if K is not None:
        intrinsics_for_image(K, w, h, name=str(intrinsics))
    return Observation(image, depth_m, K, instruction.strip())


def check_sampling(
    num_samples: int = 4, steps: int | None = None, guidance: float | None = None, seed: int = 0
) -> None:
    """Refuse sampling settings no sampler can use (before any model is loaded)."""
    if num_samples < 1:
        raise InputError(f"--samples: expected >= 1, got {num_samples}")
    if steps is not None and steps < 1:
        raise InputError(f"--steps: expected >= 1, got {steps}")
    if guidance is not None and not (math.isfinite(guidance) and guidance >= 0):
        raise InputError(f"--guidance: expected a finite number >= 0, got {guidance}")
    if seed < 0:
        raise InputError(f"--seed: expected >= 0, got {seed}")


def predict_traces(
    model: Any,
    observation: Observation,
    num_samples: int = 4,
    steps: int | None = None,
    sampler: str | None = None,
    guidance: float | None = None,
    seed: int = 0,
) -> list[Trace]:
    """``num_samples`` traces from a :class:`tracegen.model.TraceGen` (encoders run once)."""
    import torch

    check_sampling(num_samples, steps, guidance, seed)
    with torch.no_grad():
        return model.predict(
            observation.rgb,
            observation.depth,
            observation.instruction,
            K=observation.K,
            num_samples=num_samples,
            steps=steps,
            sampler=sampler,
            guidance=guidance,
            seed=seed,
        )


def sample_disagreement(traces: list[Trace]) -> dict[str, Any]:
    """How much the samples disagree, on the points that move in the medoid sample.

    endpoint_spread_px: mean over those points of the RMS distance of the samples' final positions to
    their mean (pixels); mean_spread_px: the same averaged over all steps; with depth and K also
    ``endpoint_spread_cm`` in the camera frame; pairwise_endpoint_px: mean distance between samples.
    """
    m = medoid(traces)
    ref = traces[m]
    w, h = ref.meta.image_size
    uv = np.stack([t.to_pixels() for t in traces])  # (S, N, L+1, 2)
    moving = np.linalg.norm(uv[m] - uv[m, :, :1], axis=-1).max(axis=1) > MOVING_THRESHOLD_PX
    out: dict[str, Any] = {"samples": len(traces), "medoid": m, "moving_points": int(moving.sum())}
    if len(traces) < 2 or not moving.any():
        out.update(endpoint_spread_px=0.0, mean_spread_px=0.0, pairwise_endpoint_px=0.0)
        return out
    sel = uv[:, moving]  # (S, M, L+1, 2)
    dev = np.linalg.norm(sel - sel.mean(axis=0, keepdims=True), axis=-1)  # (S, M, L+1)
    rms = np.sqrt((dev**2).mean(axis=0))  # (M, L+1)
    end = sel[:, :, -1]
    pair = np.linalg.norm(end[:, None] - end[None], axis=-1)  # (S, S, M)
    s = len(traces)
    out["endpoint_spread_px"] = round(float(rms[:, -1].mean()), 3)
    out["mean_spread_px"] = round(float(rms.mean()), 3)
    out["pairwise_endpoint_px"] = round(float(pair.sum(axis=(0, 1)).mean() / (s * (s - 1))), 3)
    out["image_size"] = [w, h]
    if ref.has_depth and ref.meta.K is not None:
        xyz = np.stack([t.to_camera_xyz()[moving, -1] for t in traces])  # (S, M, 3)
        d3 = np.linalg.norm(xyz - xyz.mean(axis=0, keepdims=True), axis=-1)
        out["endpoint_spread_cm"] = round(float(100 * np.sqrt((d3**2).mean(axis=0)).mean()), 3)
    return out


def write_prediction(
    out_dir: str | Path, observation: Observation, traces: list[Trace], extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write the prediction files (see the module docstring) and return the summary."""
    from tracegen.viz import render_overlay, save_trace_3d
    from tracegen.viz.overlay import save_png

    out = Path(out_dir)
    summary = sample_disagreement(traces)
    summary.update(extra or {})
    summary["instruction"] = observation.instruction
    summary["has_depth"] = bool(traces[0].has_depth)
    best = traces[summary["medoid"]]
    tmp = make_temp_dir(out)
    try:
        best.save(tmp / "trace.npz")
        (tmp / "samples").mkdir()
        for i, t in enumerate(traces):
            t.save(tmp / "samples" / f"sample_{i:02d}.npz")
        save_png(
            tmp / "overlay.png", render_overlay(observation.rgb, best, title=observation.instruction[:60])
        )
        others = [best] + [t for i, t in enumerate(traces) if i != summary["medoid"]]
        save_png(
            tmp / "overlay_samples.png",
            render_overlay(observation.rgb, others[:4], title=f"{len(traces)} samples"),
        )
        save_trace_3d(tmp / "trace3d.png", best)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
        out.mkdir(parents=True, exist_ok=True)
        if (out / "samples").exists():
            shutil.rmtree(out / "samples")
        for item in tmp.iterdir():
            os.replace(item, out / item.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary
