"""CoTracker3 (offline model) as an optional point tracker, loaded through ``torch.hub``.

Needs a local clone of facebookresearch/co-tracker (``tracking.cotracker_repo``) or its installed
package (``cotracker``), and its checkpoint (``tracking.cotracker_checkpoint``). Remote code is never
fetched: without either, :class:`BackendUnavailableError` says what to pass.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracegen.errors import BackendUnavailableError, InputError
from tracegen.forge.config import TrackingConfig
from tracegen.forge.tracking.base import TrackResult

HUB_REPO = "facebookresearch/co-tracker"
HUB_MODEL = "cotracker3_offline"
COTRACKER_WINDOW = 60
"""Frames per window of the offline CoTracker3 model (its published setting)."""


def load_cotracker(config: TrackingConfig):
    """The CoTracker3 offline model in eval mode, or a one-line BackendUnavailableError."""
    import torch

    repo = config.cotracker_repo
    if repo and not Path(repo).is_dir():
        raise BackendUnavailableError(
            f"tracking.cotracker_repo {repo}: folder not found (clone {HUB_REPO} there)"
        )
    if config.cotracker_checkpoint and not Path(config.cotracker_checkpoint).is_file():
        raise BackendUnavailableError(
            f"tracking.cotracker_checkpoint {config.cotracker_checkpoint}: file not found"
        )
    try:
        if repo:
            kwargs = {"checkpoint": config.cotracker_checkpoint} if config.cotracker_checkpoint else {}
            model = torch.hub.load(repo, HUB_MODEL, source="local", **kwargs)
        else:
            model = _installed_cotracker(config.cotracker_checkpoint)
    except BackendUnavailableError:
        raise
    except Exception as err:  # torch.hub raises many types (URLError, HTTPError, RuntimeError, ImportError)
        raise BackendUnavailableError(
            "CoTracker3 is unavailable "
            f"({type(err).__name__}: {str(err).splitlines()[0][:120] if str(err) else ''}); clone "
            f"{HUB_REPO} and set tracking.cotracker_repo=PATH "
            "tracking.cotracker_checkpoint=scaled_offline.pth, "
            "or use tracking.backend=lk"
        ) from None
    return model.eval()


def _installed_cotracker(checkpoint: str):
    """CoTracker3 offline from the installed ``cotracker`` package (no torch.hub, no download)."""
    import importlib.util

    if importlib.util.find_spec("cotracker") is None:
        raise BackendUnavailableError(
            f"CoTracker3: no local repo and no installed package; clone {HUB_REPO} and set "
            "tracking.cotracker_repo=PATH (or pip install it), plus "
            "tracking.cotracker_checkpoint=scaled_offline.pth; or use tracking.backend=lk"
        )
    if not checkpoint:
        raise BackendUnavailableError(
            "CoTracker3 (installed package): set tracking.cotracker_checkpoint=scaled_offline.pth "
            "(weights are never downloaded)"
        )
    from cotracker.predictor import CoTrackerPredictor

    return CoTrackerPredictor(checkpoint=checkpoint, offline=True, window_len=COTRACKER_WINDOW)


class CoTrackerTracker:
    name = "cotracker3"

    def __init__(self, config: TrackingConfig, device: str = "cpu") -> None:
        self.config = config
        self.device = device
        self.model = load_cotracker(config).to(device)

    def track(self, frames: np.ndarray, queries: np.ndarray) -> TrackResult:
        import torch

        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise InputError(f"frames: expected (T, H, W, 3) uint8 RGB, got {frames.shape}")
        video = torch.from_numpy(frames).permute(0, 3, 1, 2)[None].float().to(self.device)
        q = np.concatenate([np.zeros((len(queries), 1)), np.asarray(queries, np.float64)], axis=1)
        q_t = torch.from_numpy(q).float()[None].to(self.device)
        with torch.no_grad():
            tracks, visibility = self.model(video, queries=q_t)
        uv = tracks[0].permute(1, 0, 2).cpu().double().numpy()
        vis = visibility[0].permute(1, 0).cpu().numpy().astype(bool)
        if not np.isfinite(uv).all():
            bad = ~np.isfinite(uv).all(axis=-1)
            vis &= ~bad
            for t in range(1, uv.shape[1]):
                uv[bad[:, t], t] = uv[bad[:, t], t - 1]
        return TrackResult(uv, vis)
