"""Batched prediction for the server: several checked requests -> one model call -> per-request traces.

:func:`predict_batch` stacks requests that share a :attr:`PredictRequest.batch_key` and calls
``TraceGen.sample`` with one seed per observation, so each request draws exactly the noise that
``TraceGen.predict`` draws for it alone and gets the same traces, up to the floating-point summation order
of batched kernels (see docs/serve.md). The traces carry the same metadata as ``TraceGen.predict``'s.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.serve.schema import PredictRequest
from tracegen.trace import Trace, TraceMeta


@dataclass(frozen=True)
class Prediction:
    """The traces of one request, the model time of its batch (s), that batch's size and when it started
    (``time.perf_counter()`` seconds)."""

    traces: list[Trace]
    inference_s: float
    batch_size: int
    started_at: float = 0.0


def resolve_sampling(model: Any, request: PredictRequest) -> tuple[int, str, float]:
    """(steps, sampler, guidance) with the checkpoint's defaults filled in."""
    f = model.config.flow
    steps = f.steps if request.steps is None else request.steps
    sampler = f.solver if request.sampler is None else request.sampler
    guidance = f.guidance_scale if request.guidance is None else request.guidance
    return int(steps), sampler, float(guidance)


def predict_batch(model: Any, requests: Sequence[PredictRequest]) -> list[Prediction]:
    """Run requests that share one ``batch_key`` as one ``model.sample`` call (see the module docstring)."""
    import torch

    from tracegen.model.pipeline import end_effector_tracks, intrinsics_entries

    if not requests:
        return []
    keys = {r.batch_key for r in requests}
    if len(keys) != 1:
        raise InputError(f"predict_batch: requests of {len(keys)} different batch keys")
    first = requests[0]
    h, w = first.rgb.shape[:2]
    steps, sampler, guidance = resolve_sampling(model, first)
    has_depth = first.depth is not None
    image = torch.stack([torch.from_numpy(r.rgb).permute(2, 0, 1) for r in requests]).float() / 255.0
    if has_depth:
        depth = torch.stack([torch.from_numpy(r.depth)[None] for r in requests])
    else:
        depth = torch.zeros(len(requests), 1, h, w)
    batch = {
        "image": image,
        "depth": depth,
        "has_depth": torch.tensor([has_depth] * len(requests)),
        "instruction": [r.instruction for r in requests],
        **intrinsics_entries([r.K for r in requests], (w, h)),
    }
    start = time.perf_counter()
    with torch.no_grad():
        uvz = model.sample(batch, first.samples, steps, sampler, guidance, seed=[r.seed for r in requests])
    uvz = uvz.cpu().numpy()
    tracks = end_effector_tracks(model, batch)
    elapsed = time.perf_counter() - start
    if has_depth:
        uvz[..., 2] = np.maximum(uvz[..., 2], model.config.min_predicted_depth)
    spec = model.config.trace
    out = []
    for index, (r, row) in enumerate(zip(requests, uvz, strict=True)):
        traces = []
        ee = {} if tracks is None else {"ee_uvz": tracks[index].tolist()}
        for i in range(first.samples):
            meta = TraceMeta(
                image_size=(w, h),
                K=r.K,
                source="tracegen.predict",
                extra={
                    "instruction": r.instruction,
                    "sampler": sampler,
                    "steps": steps,
                    "guidance": guidance,
                    "seed": r.seed,
                    "sample_index": i,
                    **ee,
                },
            )
            valid = np.ones(spec.num_steps, bool)
            visible = np.ones((spec.num_points, spec.num_steps), bool)
            traces.append(Trace(row[i], valid, visible, has_depth, meta))
        out.append(Prediction(traces, elapsed, len(requests), start))
    return out
