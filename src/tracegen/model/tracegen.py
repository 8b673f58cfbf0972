"""TraceGen: encoders -> Prismatic fusion -> CogVideoX flow decoder over per-step trace increments.

See ``docs/model.md`` for the contract (batch dict, ``encode_frozen``, ``loss``, ``sample``, checkpoints).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tracegen import config as config_lib
from tracegen.devices import bf16_is_fast
from tracegen.errors import ConfigError, InputError
from tracegen.io import atomic_path
from tracegen.model import flow
from tracegen.model.batch import check_observation, check_traces
from tracegen.model.config import TraceGenConfig
from tracegen.model.decoder import TraceDecoder, pack, unpack
from tracegen.model.ee_track import EndEffectorHead
from tracegen.model.encoders import ImageEncoder, TextEncoder, count_parameters, token_grid
from tracegen.model.endpoints import ENDPOINT_CHANNELS, EndpointHead, Endpoints
from tracegen.model.fusion import PrismaticFusion
from tracegen.model.goal import (
    GOAL_DEPTH_SCALE_M,
    GOAL_PLACES,
    VIA_PLACE,
    GoalNet,
    LeadPrior,
    Places,
    read_map,
)
from tracegen.model.keypoints import (
    KEYPOINT_OFFSET_CHANNELS,
    Keypoints,
    PixelKeypointNet,
    SpatialKeypoints,
    heatmap_divergence,
)
from tracegen.model.motion_gate import MotionGate
from tracegen.model.normalization import hold_after_end, moving_points, raw_targets
from tracegen.model.preprocessing import grid_fractions, sample_grid_depth
from tracegen.model.table_plane import Plane, depth_at_height, fit_table_plane, point_height
from tracegen.trace import Trace, normalize_increments


def pooled_instruction(text_tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, T, D) text tokens and their (B, T) bool mask -> (B, D): the mean over the instruction's tokens."""
    valid = mask.float()[..., None]
    return (text_tokens.float() * valid).sum(1) / valid.sum(1).clamp_min(1.0)


def path_chamfer(pred: torch.Tensor, truth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B,) symmetric chamfer distance between a predicted path (B, L+1, C), every step, and a true one
    (B, L+1, C) over its valid steps (B, L+1) bool: the mean squared distance from each predicted step to
    the nearest true step plus that from each true step to the nearest predicted one."""
    cost = (pred[:, :, None] - truth[:, None]).pow(2).sum(-1)  # (B, L+1 pred, L+1 true)
    to_truth = torch.where(valid[:, None], cost, torch.full_like(cost, float("inf"))).amin(dim=2).mean(1)
    to_pred = cost.amin(dim=1)  # (B, L+1 true)
    count = valid.float().sum(1).clamp_min(1.0)
    return to_truth + torch.where(valid, to_pred, torch.zeros_like(to_pred)).sum(1) / count


class Located(NamedTuple):
    """What a model locates in an observation: its keypoints and each query point's expected end (None
    where the model has no such head)."""

    keypoints: Keypoints | None
    endpoints: Endpoints | None
    places: Places | None = None
    prior: torch.Tensor | None = None
    ee_track: torch.Tensor | None = None
    """(B, L+1, 3) the end-effector's predicted track, u/W, v/H, z (``fusion.ee_track``), or None."""
    ee_heights: torch.Tensor | None = None
    """(B, L+1) metres: that track's heights above the table (``fusion.ee_height``), or None."""
    table: Plane | None = None
    """The table plane of each query frame (``fusion.ee_height``; see its ``ok``), or None."""
    motion_logits: torch.Tensor | None = None
    """(B, N) logits that each query point moves (``fusion.motion_gate``), or None."""


class Conditions(NamedTuple):
    """What the decoder is conditioned on: tokens (B, S, width), their mask (B, S) bool (False = text
    padding), the local condition (B, N, D) or None, the lead prior (B, N, L, 3) added to the
    predicted clean trace (normalised units; ``fusion.goal_prior``) or None, and the motion gate (B, N)
    in [0, 1] that then multiplies it (``fusion.motion_gate``) or None."""

    cond: torch.Tensor
    mask: torch.Tensor
    local: torch.Tensor | None
    prior: torch.Tensor | None = None
    gain: torch.Tensor | None = None


CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CHECKPOINT_FORMAT = 1
PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".ckpt", ".pkl", ".pickle")
INIT_STD = 0.02
"""Standard deviation of the learned null condition and depth-mask token at initialisation."""
LOCAL_PIXEL_CHANNELS = 5
"""RGB, depth (metres) and its validity sampled under each query point (part of the local condition)."""
EE_HEAD_HIDDEN = 128
"""Width of the end-effector head's MLP (``fusion.ee_track``)."""
VIA_HEIGHT_M = 0.01
"""The via place is the first step of the end-effector's track within this height of its lowest."""
VIA_LIFT_M = 0.03
"""A track that starts within ``VIA_HEIGHT_M`` of its lowest (it starts at the table, holding: a cloth's
edge) looks for its via place only after it has first risen this much above its start."""
TABLE_FIT_SIDE = 128
"""The depth image is subsampled to at most this many pixels a side before the table plane is fitted."""


def config_digest(config: TraceGenConfig | Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of a config or of its dict as stored in ``config.json`` (ties weights
    to the config they were trained with). Checked on the stored dict, so fields added to the config
    classes later (with their defaults) do not invalidate older checkpoints."""
    data = config if isinstance(config, Mapping) else config_lib.to_dict(config)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class TraceGen(nn.Module):
    """The TraceGen model. Build with a :class:`TraceGenConfig` (see :data:`tracegen.model.PRESETS`).

    ``backbones`` optionally hands in already-built pretrained modules by stream name (``"rgb_primary"``,
    ``"rgb_secondary"``, ``"depth"``, ``"text"``) instead of loading them from their ``source``;
    ``tokenizer`` likewise for the text encoder. Checkpoints never contain frozen backbones.
    """

    def __init__(
        self,
        config: TraceGenConfig,
        backbones: Mapping[str, nn.Module] | None = None,
        tokenizer: Any = None,
    ) -> None:
        super().__init__()
        if not isinstance(config, TraceGenConfig):
            raise ConfigError(f"TraceGen: expected a TraceGenConfig, got {type(config).__name__}")
        self.config = config
        given = dict(backbones or {})
        streams: dict[str, ImageEncoder] = {}
        for name, cfg in config.streams().items():
            backbone = given.get(name)
            # The paper's depth stream is a second copy of the RGB SigLIP; when both are frozen and load
            # the same weights, one module serves both (the 1x1 stem in front stays trainable).
            if backbone is None and name == "depth" and cfg.backend == "hf" and cfg.frozen:
                for other in streams.values():
                    if other.cfg.backend == "hf" and other.cfg.frozen and other.cfg.source == cfg.source:
                        backbone = other.backbone
                        break
            streams[name] = ImageEncoder(cfg, backbone)
        self.streams = nn.ModuleDict(streams)
        self.text = TextEncoder(config.text, given.get("text"), tokenizer)
        primary = self.streams["rgb_primary"]
        width = config.fusion.width
        self.fusion = PrismaticFusion(
            [s.dim for s in self.streams.values()], primary.grid, self.text.dim, width
        )
        fc = config.fusion
        num_keypoints = fc.keypoints
        self.keypoints: SpatialKeypoints | None = None
        self.keypoint_net: PixelKeypointNet | None = None
        if num_keypoints and fc.keypoint_source == "pixels":
            self.keypoint_net = PixelKeypointNet(fc.keypoint_grid, fc.keypoint_channels, fc.keypoint_layers)
            self.keypoints = SpatialKeypoints(
                fc.keypoint_channels, fc.keypoint_grid, num_keypoints, width, fc.keypoint_frequencies
            )
        elif num_keypoints:
            self.keypoints = SpatialKeypoints(
                width, primary.grid, num_keypoints, width, fc.keypoint_frequencies
            )
        # every condition token before the instruction's (image tokens, then keypoint tokens)
        self.num_visual_tokens = self.fusion.num_visual_tokens + num_keypoints
        self.num_cond_tokens = self.num_visual_tokens + self.text.num_tokens
        self.null_condition = nn.Parameter(torch.randn(self.num_cond_tokens, width) * INIT_STD)
        self.depth_mask_token = (
            nn.Parameter(torch.randn(1, 1, self.streams["depth"].dim) * INIT_STD)
            if "depth" in self.streams
            else None
        )
        local_dim = config.decoder.local_condition_dim
        visual_width = sum(st.dim for st in self.streams.values())
        self.endpoint_net: PixelKeypointNet | None = None
        self.endpoint_head: EndpointHead | None = None
        if fc.endpoints:
            self.endpoint_net = PixelKeypointNet(fc.keypoint_grid, fc.keypoint_channels, fc.keypoint_layers)
            self.endpoint_head = EndpointHead(
                visual_width + LOCAL_PIXEL_CHANNELS + self.text.dim,
                fc.keypoint_channels,
                fc.keypoint_grid,
                fc.endpoint_dim,
                fc.keypoint_frequencies,
                follow=fc.endpoint_follow,
                key_position=fc.endpoint_key_position,
            )
        self.goal_net = (
            GoalNet(
                fc.keypoint_grid,
                fc.goal_channels,
                self.text.dim,
                depth_maps=fc.goal_depth,
                places=GOAL_PLACES + int(fc.ee_via),
            )
            if fc.goal
            else None
        )
        self.motion_gate = MotionGate(local_dim, fc.goal_channels) if fc.motion_gate else None
        self.lead_prior = (
            LeadPrior(local_dim, config.trace.horizon, fc.goal_channels, z_gain=float(fc.goal_depth))
            if fc.goal_prior
            else None
        )
        self.ee_head = (
            EndEffectorHead(
                self.text.dim,
                config.trace.horizon,
                EE_HEAD_HIDDEN,
                heights=fc.ee_height,
                via=fc.ee_via,
                height_legs=fc.ee_height_legs,
                end_at_goal=fc.ee_end_at_goal,
            )
            if fc.ee_track
            else None
        )
        self.local_proj: nn.Module | None = None
        if local_dim:
            local_in = visual_width + LOCAL_PIXEL_CHANNELS + KEYPOINT_OFFSET_CHANNELS * num_keypoints
            local_in += ENDPOINT_CHANNELS * int(fc.endpoints)
            local_in += KEYPOINT_OFFSET_CHANNELS * GOAL_PLACES * int(fc.goal)
            self.local_proj = nn.Sequential(
                nn.Linear(local_in, width), nn.GELU(), nn.Linear(width, local_dim)
            )
        self.decoder = TraceDecoder(config.decoder, config.trace, width, self.num_cond_tokens)

    # ------------------------------------------------------------------ basics

    @property
    def device(self) -> torch.device:
        return self.null_condition.device

    def _autocast(self) -> contextlib.AbstractContextManager:
        """bf16 autocast when the config asks for it and the device runs bf16 natively
        (:func:`tracegen.devices.bf16_is_fast`); fp32 otherwise."""
        if not (self.config.autocast_bf16 and bf16_is_fast(self.device)):
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Every parameter that receives gradients (frozen backbones excluded)."""
        return [p for p in self.parameters() if p.requires_grad]

    def named_trainable_parameters(self) -> Iterator[tuple[str, nn.Parameter]]:
        return ((n, p) for n, p in self.named_parameters() if p.requires_grad)

    def frozen_prefixes(self) -> list[str]:
        """State-dict prefixes of frozen pretrained backbones (referenced by id/path, never saved)."""
        out = [f"streams.{name}.backbone." for name, s in self.streams.items() if s.frozen]
        if self.text.frozen:
            out.append("text.backbone.")
        return out

    def parameter_counts(self) -> dict[str, tuple[int, int]]:
        """(total, trainable) parameters per part; shared backbones are counted once."""
        parts: dict[str, tuple[int, int]] = {}
        seen: set[int] = set()
        for name, stream in self.streams.items():
            if id(stream.backbone) in seen:
                parts[f"{name}.backbone (shared)"] = (0, 0)
            else:
                seen.add(id(stream.backbone))
                parts[f"{name}.backbone"] = count_parameters(stream.backbone)
            head = [stream.norm] + ([stream.stem] if stream.stem is not None else [])
            counts = [count_parameters(m) for m in head]
            parts[f"{name}.head"] = (sum(c[0] for c in counts), sum(c[1] for c in counts))
        parts["text.backbone"] = count_parameters(self.text.backbone)
        parts["text.head"] = count_parameters(self.text.norm)
        parts["fusion"] = count_parameters(self.fusion)
        if self.keypoints is not None:
            nets = [self.keypoints] + ([self.keypoint_net] if self.keypoint_net is not None else [])
            counts = [count_parameters(m) for m in nets]
            parts["keypoints"] = (sum(c[0] for c in counts), sum(c[1] for c in counts))
        for label, modules in (
            ("end points", [self.endpoint_net, self.endpoint_head]),
            ("goal", [self.goal_net]),
            ("end-effector track", [self.ee_head]),
            ("local condition", [self.local_proj]),
        ):
            counts = [count_parameters(m) for m in modules if m is not None]
            if counts:
                parts[label] = (sum(c[0] for c in counts), sum(c[1] for c in counts))
        extra = self.null_condition.numel() + (
            self.depth_mask_token.numel() if self.depth_mask_token is not None else 0
        )
        parts["null condition + depth-mask token"] = (extra, extra)
        parts["decoder"] = count_parameters(self.decoder)
        return parts

    # ------------------------------------------------------------------ conditioning

    def _stream_input(self, batch: Mapping[str, Any], name: str) -> torch.Tensor:
        key = "depth" if name == "depth" else "image"
        return batch[key].to(self.device, torch.float32)

    @torch.no_grad()
    def encode_frozen(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Outputs of the frozen, cacheable backbones only (float32, no grad, deterministic).

        Keys: the cacheable stream names (``rgb_primary``, ``rgb_secondary``; ``depth`` only if no
        trainable stem precedes it) with (B, n, d) tokens, and ``text`` (B, T, d) + ``text_mask`` (B, T)
        bool when the text encoder is frozen. This is what a feature cache stores.
        """
        check_observation(batch)
        out: dict[str, torch.Tensor] = {}
        with self._autocast():
            for name, stream in self.streams.items():
                if stream.cacheable:
                    out[name] = stream.backbone_tokens(self._stream_input(batch, name)).float()
            if self.text.cacheable:
                tokens, mask = self.text.backbone_tokens(list(batch["instruction"]), self.device)
                out["text"], out["text_mask"] = tokens.float(), mask
        return out

    def _cached(
        self, frozen: Mapping[str, torch.Tensor] | None, key: str, shape: tuple[int, ...]
    ) -> torch.Tensor | None:
        if frozen is None or key not in frozen:
            return None
        value = frozen[key]
        if tuple(value.shape) != shape:
            raise InputError(f"frozen[{key!r}]: expected shape {shape}, got {tuple(value.shape)}")
        return value.to(self.device)

    def condition(
        self, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused condition tokens (B, S, width) and their mask (B, S) bool (False = text padding)."""
        c = self.conditions(batch, frozen)
        return c.cond, c.mask

    def conditions(
        self, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None = None
    ) -> Conditions:
        """:class:`Conditions`: condition tokens (B, S, width), their mask (B, S), the local condition
        (B, N, D) or None, the lead prior (B, N, L, 3) or None.

        The local condition (``decoder.local_condition_dim`` > 0) is, per query point, every visual
        stream's token map and the RGB-D pixel sampled (bilinearly) under that point, and with
        ``fusion.keypoints`` the offsets (u/W, v/H and depth in metres) from the point to each keypoint,
        projected to D.
        """
        cond, mask, local, located = self._conditions(batch, frozen)
        gain = None if located.motion_logits is None else torch.sigmoid(located.motion_logits)
        return Conditions(cond, mask, local, located.prior, gain)

    def _conditions(
        self,
        batch: Mapping[str, Any],
        frozen: Mapping[str, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, Located]:
        """:meth:`conditions` plus what the model located (keypoints, end points, places); ``generator``
        draws the training noise of ``fusion.goal_teacher``."""
        b = check_observation(batch)
        has_depth = batch["has_depth"].to(self.device)
        visual = []
        with self._autocast():
            for name, stream in self.streams.items():
                raw = self._cached(frozen, name, (b, stream.num_tokens, stream.dim))
                if raw is None:
                    x = self._stream_input(batch, name)
                    with torch.no_grad() if stream.cacheable else contextlib.nullcontext():
                        raw = stream.backbone_tokens(x)
                tokens = stream.head(raw.float())
                if name == "depth":
                    tokens = torch.where(
                        has_depth[:, None, None], tokens, self.depth_mask_token.to(tokens.dtype)
                    )
                visual.append(tokens)
            text_tokens, mask = self._text_tokens(batch, frozen)
            cond = self.fusion(visual, text_tokens)
            keypoints = None
            if self.keypoints is not None:
                n_image = self.fusion.num_visual_tokens
                source = cond[:, :n_image]
                if self.keypoint_net is not None:
                    source = self.keypoint_net(self._rgbd_pixels(batch))
                positions, kp_tokens, kp_logits = self.keypoints(source)
                keypoints = Keypoints(positions.float(), kp_logits.float())
                cond = torch.cat([cond[:, :n_image], kp_tokens.to(cond.dtype), cond[:, n_image:]], dim=1)
            local, endpoints, places, prior = None, None, None, None
            ee_track, ee_heights, table = None, None, None
            if self.local_proj is not None:
                instruction = pooled_instruction(text_tokens, mask)
                read, read_z, via = None, None, None
                if self.goal_net is not None:
                    places, read, read_z, table, via = self._goal_places(batch, instruction, generator)
                local, endpoints = self._local_condition(
                    batch, visual, None if keypoints is None else keypoints.positions, instruction, read
                )
                if read is not None and (self.lead_prior is not None or self.ee_head is not None):
                    step = self._place_step(batch, read, read_z)
                    if self.ee_head is not None:
                        ee_track, ee_heights = self._ee_track(
                            batch, instruction, step, read, read_z, table, via
                        )
                    if self.lead_prior is not None:
                        path = None
                        if self.config.fusion.prior_path == "ee_track" and ee_track is not None:
                            scale = torch.tensor(self.config.trace.increment_scale, device=self.device)
                            path = ((ee_track[:, 1:] - ee_track[:, :1]) / scale).detach()
                        prior = self.lead_prior(local, step, path)
        full_mask = torch.cat([mask.new_ones(b, self.num_visual_tokens), mask], dim=1)
        motion_logits = None
        if self.motion_gate is not None and local is not None:
            motion_logits = self.motion_gate(local)
        located = Located(keypoints, endpoints, places, prior, ee_track, ee_heights, table, motion_logits)
        return cond.float(), full_mask, None if local is None else local.float(), located

    def _text_tokens(
        self, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The instruction's tokens after the trainable text head (B, T, width) and their mask (B, T) bool
        (False = padding); the frozen backbone's output from ``frozen`` when the cache holds it."""
        b = batch["image"].shape[0]
        text = self._cached(frozen, "text", (b, self.text.num_tokens, self.text.dim))
        if text is not None:
            mask = self._cached(frozen, "text_mask", (b, self.text.num_tokens))
            if mask is None:
                raise InputError("frozen: has 'text' but no 'text_mask'")
            mask = mask.bool()
        else:
            with torch.no_grad() if self.text.cacheable else contextlib.nullcontext():
                text, mask = self.text.backbone_tokens(list(batch["instruction"]), self.device)
        return self.text.head(text.float()), mask

    def _goal_places(
        self, batch: Mapping[str, Any], instruction: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[Places, torch.Tensor, torch.Tensor | None, Plane | None, torch.Tensor | None]:
        """The goal net's places, what the decoder and the end-effector head read of them (positions
        (B, 2, 2), depths (B, 2) or None), the table plane (``fusion.ee_height``) and the via place (B, 2)
        the head reads (``fusion.ee_via``), each None where the config has no such part."""
        places = self.goal_net(self._rgbd_pixels(batch), instruction)
        read, read_z = self._places_read(batch, places, generator)
        table, via = None, None
        if self.config.fusion.ee_height and self.ee_head is not None:
            table = self.table_plane(batch)
        if self.config.fusion.ee_via and table is not None:
            via = self._via_read(batch, places, table, generator)
        return places, read, read_z, table, via

    def locate_end_effector(
        self,
        batch: Mapping[str, Any],
        frozen: Mapping[str, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> Located:
        """Only what the end-effector's own track needs — the text head, the goal net's places, the table
        plane and the head — without the visual streams, the fusion or the decoder: the track (B, L+1, 3)
        the controller follows, the same as :meth:`locate` gives, at a fraction of its cost."""
        check_observation(batch)
        if self.goal_net is None or self.ee_head is None:
            raise ConfigError("TraceGen: the end-effector track needs fusion.goal_net and fusion.ee_track")
        with self._autocast():
            text_tokens, mask = self._text_tokens(batch, frozen)
            instruction = pooled_instruction(text_tokens, mask)
            places, read, read_z, table, via = self._goal_places(batch, instruction, generator)
            step = self._place_step(batch, read, read_z)
            ee_track, ee_heights = self._ee_track(batch, instruction, step, read, read_z, table, via)
        return Located(None, None, places, None, ee_track, ee_heights, table, None)

    def _places_read(
        self, batch: Mapping[str, Any], places: Places, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The places the decoder reads, (B, 2, 2) image fractions, and with ``fusion.goal_depth`` their
        depths (B, 2) metres (0 = unknown): the goal net's, or in training with ``fusion.goal_teacher``
        those of the training trace plus noise (the net's where a trace has no moving point; the
        end-effector's own depths where the sample has its track). Detached either way."""
        fc = self.config.fusion
        positions = places.positions[:, :GOAL_PLACES].detach()
        z = None
        if places.depth_maps is not None:
            z = self._place_depths(batch, positions, places.depth_maps).detach()
        if not (self.training and fc.goal_teacher and "uvz" in batch):
            return positions, z
        with torch.no_grad():
            target, has = self.keypoint_places(batch, "lead")
            noise = torch.randn(target.shape, device=target.device, generator=generator) * fc.goal_noise
            positions = torch.where(has[:, None, None], target + noise, positions).detach()
            if z is not None:
                ee, has_ee = self.end_effector_places(batch)
                taught = self._place_depths(batch, positions, places.depth_maps)
                if ee is not None:
                    taught = torch.where(has_ee[:, None], ee[..., 2], taught)
                z = taught.detach()
        return positions, z

    def _ee_track(
        self,
        batch: Mapping[str, Any],
        instruction: torch.Tensor,
        step: torch.Tensor,
        places: torch.Tensor,
        z: torch.Tensor | None,
        table: Plane | None = None,
        via: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, L+1, 3) absolute u/W, v/H, z of the end-effector: its start place (and depth there: the
        places' depths with ``fusion.goal_depth``, else the depth image's) plus the head's displacements;
        and with a ``table`` its heights (B, L+1) metres, which give z along each step's ray where the
        table was found (the head's z elsewhere), else None. ``via`` (B, 2): the via place, image
        fractions (``fusion.ee_via``)."""
        if self.ee_head is None:
            raise ConfigError("TraceGen: the end-effector track needs fusion.ee_track")
        if z is None:
            z = self._depth_at(batch, places)
        start_uv, start_z = places[:, 1].float(), z[:, 1].float()
        scale = torch.tensor(self.config.trace.increment_scale, device=start_uv.device, dtype=torch.float32)
        start_height = None
        if table is not None:
            K, wh = self._intrinsics(batch)
            start_height = point_height(table, start_uv[:, None], start_z[:, None], K, wh)[:, 0]
        via_step = None
        if via is not None:
            to_via = (via.float() - start_uv) / scale[:2]
            via_step = torch.cat([to_via, torch.zeros_like(to_via[:, :1])], dim=-1)
        out = self.ee_head(instruction, step, start_height, via_step)
        disp = out.displacement * scale  # (B, L, 3)
        uv = torch.cat([start_uv[:, None], start_uv[:, None] + disp[..., :2]], dim=1)  # (B, L+1, 2)
        depth = torch.cat([start_z[:, None], start_z[:, None] + disp[..., 2]], dim=1)  # (B, L+1)
        heights = None
        if table is not None and start_height is not None and out.heights is not None:
            heights = start_height[:, None] + out.heights * scale[2]
            on_table = depth_at_height(table, uv, heights, K, wh)
            usable = table.ok & (start_z > 0)
            depth = torch.where(usable[:, None], on_table, depth)
        return torch.cat([uv, depth[..., None]], dim=-1), heights

    def _via_read(
        self,
        batch: Mapping[str, Any],
        places: Places,
        table: Plane,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """(B, 2) the via place the end-effector head reads: the goal net's, or in training with
        ``fusion.goal_teacher`` the sample's own (:meth:`via_places`) plus noise. Detached."""
        fc = self.config.fusion
        via = places.positions[:, VIA_PLACE].detach()
        if not (self.training and fc.goal_teacher and "ee_uvz" in batch):
            return via
        with torch.no_grad():
            target, has = self.via_places(batch, table)
            noise = torch.randn(target.shape, device=target.device, generator=generator) * fc.goal_noise
            return torch.where(has[:, None], target + noise, via).detach()

    def via_places(self, batch: Mapping[str, Any], table: Plane) -> tuple[torch.Tensor, torch.Tensor]:
        """Where the end-effector first comes down: (B, 2) u/W, v/H of the first valid step of its logged
        track within ``VIA_HEIGHT_M`` of its lowest height over the ``table`` — for a track that starts
        that low (a held cloth edge), lowest after it has first risen ``VIA_LIFT_M``: where it lays the
        edge down — and (B,) bool, which samples have it (a track, depth and a table)."""
        ee, has_ee = self.end_effector_places(batch)
        b = len(batch["valid"])
        if ee is None:
            return torch.zeros(b, 2, device=self.device), has_ee
        truth = batch["ee_uvz"].to(self.device, torch.float32)
        K, wh = self._intrinsics(batch)
        heights = point_height(table, truth[..., :2], truth[..., 2], K, wh)  # (B, L+1)
        valid = batch["valid"].to(self.device)
        heights = torch.where(valid, heights, torch.full_like(heights, float("inf")))
        start = heights[:, :1]
        starts_low = start <= heights.amin(dim=1, keepdim=True) + VIA_HEIGHT_M
        lifted = (heights > start + VIA_LIFT_M) & valid
        after_lift = lifted.long().cummax(dim=1).values.bool()  # from the first lift on
        searched = torch.where(starts_low & after_lift.any(dim=1, keepdim=True), after_lift, valid)
        rest = torch.where(searched, heights, torch.full_like(heights, float("inf")))
        low = searched & (rest <= rest.amin(dim=1, keepdim=True) + VIA_HEIGHT_M)
        first = low.float().argmax(dim=1)  # the first True
        via = truth[torch.arange(b, device=self.device), first, :2]
        has = has_ee & table.ok & batch["has_depth"].to(self.device).bool()
        return via, has

    def table_plane(self, batch: Mapping[str, Any]) -> Plane:
        """The table plane of each query frame's depth image (:func:`fit_table_plane` on the depth at
        most ``TABLE_FIT_SIDE`` pixels a side); ``ok`` is False without depth or intrinsics."""
        depth = self._rgbd_pixels(batch)[:, 3:4]
        side = max(depth.shape[-2:])
        if side > TABLE_FIT_SIDE:
            size = [max(1, round(n * TABLE_FIT_SIDE / side)) for n in depth.shape[-2:]]
            depth = F.interpolate(depth, size=size, mode="nearest")
        K, wh = self._intrinsics(batch)
        plane = fit_table_plane(depth, K, wh)
        has_k = batch["has_K"].to(self.device).bool() if "has_K" in batch else torch.zeros_like(plane.ok)
        return plane._replace(ok=plane.ok & has_k & batch["has_depth"].to(self.device).bool())

    def _intrinsics(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, 3) intrinsics and (B, 2) the image size (pixels) they belong to; the identity and the
        image's own size where the batch has none (``has_K`` then says so)."""
        b, _, h, w = batch["image"].shape
        if "K" in batch and "image_wh" in batch:
            return (
                batch["K"].to(self.device, torch.float32),
                batch["image_wh"].to(self.device, torch.float32),
            )
        eye = torch.eye(3, device=self.device).expand(b, 3, 3)
        return eye, torch.tensor([[w, h]], device=self.device, dtype=torch.float32).expand(b, 2)

    def ee_track_loss(
        self,
        batch: Mapping[str, Any],
        track: torch.Tensor,
        heights: torch.Tensor | None = None,
        table: Plane | None = None,
    ) -> torch.Tensor:
        """Mean squared error, in normalised target units, of the predicted end-effector displacements
        (track (B, L+1, 3)) from the sample's own (``ee_uvz``; z only with depth); mean over samples
        with a track (0 without any). With ``heights`` (B, L+1) and the ``table`` they stand on, z is
        replaced, where the table was found, by the error of the heights at every step (the true track's
        heights above the same plane). With ``fusion.ee_path_loss`` > 0, plus that weight times the
        path's chamfer distance (:func:`path_chamfer`, same units): the path's shape whatever its timing."""
        ee, has_ee = self.end_effector_places(batch)
        if ee is None or not bool(has_ee.any()):
            return track.sum() * 0.0
        truth = batch["ee_uvz"].to(self.device, torch.float32)
        scale = torch.tensor(self.config.trace.increment_scale, device=track.device, dtype=torch.float32)
        err = ((track[:, 1:] - track[:, :1]) - (truth[:, 1:] - truth[:, :1])) / scale
        sq = err.pow(2).mean(dim=1)  # (B, 3)
        pred_path, true_path = track / scale, truth / scale
        if heights is not None and table is not None:
            K, wh = self._intrinsics(batch)
            true_heights = point_height(table, truth[..., :2], truth[..., 2], K, wh)
            height_sq = ((heights - true_heights) / scale[2]).pow(2).mean(dim=1)
            sq = torch.cat([sq[:, :2], torch.where(table.ok, height_sq, sq[:, 2])[:, None]], dim=1)
            ok = table.ok[:, None]
            pred_path = torch.cat(
                [pred_path[..., :2], torch.where(ok, heights / scale[2], pred_path[..., 2])[..., None]], -1
            )
            true_path = torch.cat(
                [true_path[..., :2], torch.where(ok, true_heights / scale[2], true_path[..., 2])[..., None]],
                -1,
            )
        axes = torch.ones(3, device=track.device)
        no_z = torch.tensor([1.0, 1.0, 0.0], device=track.device)
        weight = torch.where(batch["has_depth"].to(self.device)[:, None], axes, no_z)
        weight = weight * has_ee[:, None].float()  # (B, 3)
        loss = (sq * weight).sum() / weight.sum().clamp_min(1.0)
        if self.config.fusion.ee_path_loss > 0:
            valid = batch["valid"].to(self.device)
            chamfer = path_chamfer(pred_path * weight[:, None], true_path * weight[:, None], valid)
            has = has_ee.float()
            loss = loss + self.config.fusion.ee_path_loss * (chamfer * has).sum() / has.sum().clamp_min(1.0)
        return loss

    def _place_depths(
        self, batch: Mapping[str, Any], positions: torch.Tensor, maps: torch.Tensor
    ) -> torch.Tensor:
        """(B, 2) metres: the depth image at each place plus the goal net's depth map there (0 where the
        image has no depth)."""
        z = self._depth_at(batch, positions)
        return torch.where(z > 0, z + read_map(maps, positions), torch.zeros_like(z))

    def _depth_at(self, batch: Mapping[str, Any], places: torch.Tensor) -> torch.Tensor:
        """(B, M) the depth image (metres, 0 = none) at places (B, M, 2) in image fractions."""
        depth = self._rgbd_pixels(batch)[:, 3:4]
        return F.grid_sample(depth, places.float()[:, None] * 2.0 - 1.0, align_corners=False)[:, 0, 0]

    def _place_step(
        self, batch: Mapping[str, Any], places: torch.Tensor, z: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, 3) the step from the start place to the goal place (places (B, 2, 2) image fractions) in
        normalised target units: du, dv and dz — between the places' depths ``z`` (B, 2) metres when
        given, else the depth image's between them (0 where either has none)."""
        if z is None:
            z = self._depth_at(batch, places)
        dz = torch.where((z > 0).all(dim=1), z[:, 0] - z[:, 1], torch.zeros_like(z[:, 0]))
        step = torch.cat([places[:, 0] - places[:, 1], dz[:, None]], dim=1).float()
        scale = torch.tensor(self.config.trace.increment_scale, device=step.device, dtype=step.dtype)
        return step / scale

    def _query_grid(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The query points in ``grid_sample`` coordinates (B, 1, N, 2), x then y in [-1, 1]."""
        b, _, h, w = batch["image"].shape
        uv = grid_fractions(h, w, self.config.trace.grid_size, self.device)  # (N, 2) u/W, v/H
        pixel = uv * torch.tensor([w, h], device=self.device, dtype=uv.dtype)
        size = torch.tensor([w, h], device=self.device, dtype=uv.dtype)
        xy = (pixel + 0.5) / size * 2.0 - 1.0
        return xy[None, None].expand(b, 1, -1, 2)

    def _rgbd_pixels(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """(B, 5, H, W): RGB in [0, 1], depth in metres (0 without depth) and its validity."""
        image = batch["image"].to(self.device, torch.float32)
        depth = batch["depth"].to(self.device, torch.float32)
        has_depth = batch["has_depth"].to(self.device)[:, None, None, None]
        depth = torch.where(has_depth, depth, torch.zeros_like(depth))
        return torch.cat([image, depth, (depth > 0).float()], dim=1)

    def _local_condition(
        self,
        batch: Mapping[str, Any],
        visual: list[torch.Tensor],
        keypoints: torch.Tensor | None = None,
        instruction: torch.Tensor | None = None,
        places: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, Endpoints | None]:
        """(B, N, local_condition_dim): features under each query point and, given keypoints (B, K, 2),
        the offsets to them: du, dv in image fractions, dz in metres from the depth image (0 where
        either point has no depth); the same to the goal net's places (B, 2, 2), given them (detached);
        with ``fusion.endpoints`` the same to each point's expected end,
        which the head computes from those features and the pooled ``instruction`` (B, text dim)
        (see :meth:`conditions`). Also returns the end points (or None)."""
        grid = self._query_grid(batch)
        feats = []
        for tokens in visual:
            b, n, d = tokens.shape
            side = token_grid(n)
            fmap = tokens.float().transpose(1, 2).reshape(b, d, side, side)
            feats.append(F.grid_sample(fmap, grid, mode="bilinear", align_corners=False)[:, :, 0])
        pixels = self._rgbd_pixels(batch)
        feats.append(F.grid_sample(pixels, grid, mode="bilinear", align_corners=False)[:, :, 0])
        per_point = torch.cat(feats, dim=1).transpose(1, 2)  # (B, N, C)
        query = (grid[:, 0] + 1.0) / 2.0  # (B, N, 2) image fractions, as the keypoints
        depth, z_query = pixels[:, 3:4], feats[-1][:, 3]  # (B, 1, H, W), (B, N)

        def depth_at(places: torch.Tensor) -> torch.Tensor:
            """(B, M) depth image (metres, 0 = none) at places (B, M, 2) in image fractions."""
            return F.grid_sample(depth, places.float()[:, None] * 2.0 - 1.0, align_corners=False)[:, 0, 0]

        def steps(offsets: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            """(B, N, M, 2) offsets + depth at the places (broadcast to (B, N, M)) -> (B, N, M, 3)."""
            zq = z_query[:, :, None]
            dz = torch.where((z > 0) & (zq > 0), z - zq, torch.zeros_like(z - zq))
            return torch.cat([offsets, dz[..., None]], dim=-1)

        parts = [per_point]
        if keypoints is not None:
            kp = keypoints.float()
            parts.append(steps(kp[:, None] - query[:, :, None], depth_at(kp)[:, None, :]).flatten(2))
        if places is not None:
            pl = places.detach().float()
            parts.append(steps(pl[:, None] - query[:, :, None], depth_at(pl)[:, None, :]).flatten(2))
        endpoints = None
        if self.endpoint_head is not None and self.endpoint_net is not None:
            if instruction is None:
                raise ValueError("TraceGen: the end-point head needs the pooled instruction")
            point_in = torch.cat([per_point, instruction[:, None].expand(-1, per_point.shape[1], -1)], -1)
            lead = None
            if self.config.fusion.endpoint_follow and keypoints is not None:
                lead = keypoints[:, 0].float() - keypoints[:, 1].float()  # (B, 2) goal - start
            endpoints = self.endpoint_head(point_in, query, self.endpoint_net(pixels), lead)
            end = endpoints.positions
            parts.append(steps((end - query)[:, :, None], depth_at(end)[:, :, None]).flatten(2))
        return self.local_proj(torch.cat(parts, dim=-1)), endpoints

    def drop_condition(
        self, cond: torch.Tensor, mask: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Condition dropout for classifier-free guidance: per sample, the whole condition becomes the
        learned null condition with probability ``cond_drop_prob``; otherwise the text tokens alone become
        their null tokens with probability ``text_drop_prob``. Returns (cond, mask, dropped (B,) bool)."""
        f = self.config.flow
        b = cond.shape[0]
        draw = torch.rand(b, 2, device=cond.device, generator=generator)
        drop_all = draw[:, 0] < f.cond_drop_prob
        drop_text = (~drop_all) & (draw[:, 1] < f.text_drop_prob)
        null = self.null_condition[None].to(cond.dtype).expand_as(cond)
        is_text = torch.arange(cond.shape[1], device=cond.device) >= self.num_visual_tokens
        replace = drop_all[:, None] | (drop_text[:, None] & is_text[None])  # (B, S)
        cond = torch.where(replace[..., None], null, cond)
        mask = mask | replace
        return cond, mask, drop_all

    @staticmethod
    def drop_local(local: torch.Tensor | None, dropped: torch.Tensor) -> torch.Tensor | None:
        """The local condition (or the lead prior) of samples whose whole condition was dropped becomes
        zero (the null)."""
        if local is None:
            return None
        where = dropped.reshape(-1, *([1] * (local.dim() - 1)))
        return torch.where(where, torch.zeros_like(local), local)

    # ------------------------------------------------------------------ training

    def raw_targets(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """Unnormalised targets (B, N, L, 3) of ``flow.target`` and the loss mask (B, N, L, 3) bool."""
        f = self.config.flow
        return raw_targets(
            batch["uvz"].to(self.device, torch.float32),
            batch["valid"].to(self.device),
            batch["visible"].to(self.device),
            batch["has_depth"].to(self.device),
            f.target,
            f.mask_invisible,
            f.hold_end,
        )

    def targets(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised targets x0 (B, N, L, 3) (zero where masked) and the loss mask (B, N, L, 3) bool.

        ``flow.target`` chooses per-step increments or displacements from step 0
        (:mod:`tracegen.model.normalization`); ``trace.increment_scale`` divides them.
        """
        spec = self.config.trace
        raw, mask = self.raw_targets(batch)
        if not bool(torch.isfinite(raw[mask]).all()):
            raise InputError("batch['uvz']: NaN or inf inside valid steps")
        x0 = normalize_increments(raw, spec.increment_scale, spec.increment_clip)
        return torch.where(mask, x0, torch.zeros((), device=x0.device)), mask

    def loss_weights(self, batch: Mapping[str, Any]) -> torch.Tensor | None:
        """Per-point loss weights (B, N, 1, 1): ``flow.moving_weight`` for moving points, else 1."""
        f = self.config.flow
        if f.moving_weight == 1.0:
            return None
        raw, mask = self.raw_targets(batch)
        moving = moving_points(raw, mask, f.moving_threshold, f.target)
        return torch.where(moving, f.moving_weight, 1.0)[:, :, None, None]

    def loss(
        self,
        batch: Mapping[str, Any],
        frozen: Mapping[str, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
        objective: str = "trace",
    ) -> dict[str, torch.Tensor]:
        """Flow-matching loss on the normalised targets (on v, or on x0 with ``flow.prediction="sample"``);
        mean over valid elements only. ``objective="end_effector"``: :meth:`end_effector_loss` instead.

        Condition dropout (CFG training) happens only in ``train()`` mode. Keys: ``loss`` (scalar,
        differentiable) and detached diagnostics ``loss_uv``, ``loss_z``, ``t_mean``, ``valid_fraction``,
        ``cond_dropped``.
        """
        if objective == "end_effector":
            return self.end_effector_loss(batch, frozen, generator)
        if objective != "trace":
            raise ConfigError(f"objective: expected 'trace' or 'end_effector', got {objective!r}")
        check_observation(batch)
        check_traces(batch, self.config.trace)
        x0, mask = self.targets(batch)
        weight = self.loss_weights(batch)
        cond, cmask, local, located = self._conditions(batch, frozen, generator)
        b = x0.shape[0]
        dropped = torch.zeros(b, dtype=torch.bool, device=self.device)
        prior = located.prior
        if self.training:
            cond, cmask, dropped = self.drop_condition(cond, cmask, generator)
            local = self.drop_local(local, dropped)
            prior = self.drop_local(prior, dropped)
        t = flow.sample_time(b, self.config.flow, self.device, generator)
        noise = torch.randn(x0.shape, device=self.device, generator=generator)
        g, s = self.config.trace.grid_size, self.decoder.steps_per_frame
        xt = flow.interpolate(pack(x0, g, s), pack(noise, g, s), t)
        with self._autocast():
            v = self.decoder(xt, t, cond, cmask, local)
        pred = unpack(v.float(), s)
        if prior is not None:
            pred = pred + prior
        if located.motion_logits is not None:
            gain = torch.sigmoid(located.motion_logits)
            gain = torch.where(dropped[:, None], torch.ones_like(gain), gain)
            pred = pred * gain[..., None, None]
        target = x0 if self.config.flow.prediction == "sample" else flow.velocity_target(x0, noise)
        loss = flow.masked_mse(pred, target, mask, weight)
        fc = self.config.fusion
        keypoint_loss = torch.zeros((), device=self.device)
        if located.keypoints is not None and fc.keypoint_supervision > 0:
            keypoint_loss = self.keypoint_loss(batch, located.keypoints)
            loss = loss + fc.keypoint_supervision * keypoint_loss
        endpoint_loss = torch.zeros((), device=self.device)
        if located.endpoints is not None and fc.endpoint_supervision > 0:
            endpoint_loss = self.endpoint_loss(batch, located.endpoints)
            loss = loss + fc.endpoint_supervision * endpoint_loss
        goal_loss = torch.zeros((), device=self.device)
        if located.places is not None:
            goal_loss = self.goal_loss(batch, located.places, located.table)
            loss = loss + fc.goal_supervision * goal_loss
        gate_loss = torch.zeros((), device=self.device)
        if located.motion_logits is not None and fc.motion_gate_supervision > 0:
            gate_loss = self.motion_gate_loss(batch, located.motion_logits)
            loss = loss + fc.motion_gate_supervision * gate_loss
        ee_loss = torch.zeros((), device=self.device)
        if located.ee_track is not None:
            ee_loss = self.ee_track_loss(batch, located.ee_track, located.ee_heights, located.table)
            loss = loss + fc.ee_track_supervision * ee_loss
        with torch.no_grad():
            loss_uv = flow.masked_mse(pred[..., :2], target[..., :2], mask[..., :2])
            loss_z = flow.masked_mse(pred[..., 2:], target[..., 2:], mask[..., 2:])
        return {
            "loss": loss,
            "loss_uv": loss_uv,
            "loss_z": loss_z,
            "t_mean": t.mean().detach(),
            "valid_fraction": mask.float().mean(),
            "cond_dropped": dropped.float().mean(),
            "loss_keypoints": keypoint_loss.detach(),
            "loss_endpoints": endpoint_loss.detach(),
            "loss_goal": goal_loss.detach(),
            "loss_ee_track": ee_loss.detach(),
            "loss_motion_gate": gate_loss.detach(),
        }

    def end_effector_loss(
        self,
        batch: Mapping[str, Any],
        frozen: Mapping[str, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """The goal net's and the end-effector head's losses alone (``fusion.goal_supervision`` and
        ``fusion.ee_track_supervision`` weights), through :meth:`locate_end_effector`: no decoder, so the
        trace itself is not trained. Keys: ``loss``, ``loss_goal``, ``loss_ee_track``."""
        check_traces(batch, self.config.trace)
        located = self.locate_end_effector(batch, frozen, generator)
        fc = self.config.fusion
        goal_loss = self.goal_loss(batch, located.places, located.table)
        ee_loss = self.ee_track_loss(batch, located.ee_track, located.ee_heights, located.table)
        loss = fc.goal_supervision * goal_loss + fc.ee_track_supervision * ee_loss
        return {"loss": loss, "loss_goal": goal_loss.detach(), "loss_ee_track": ee_loss.detach()}

    def motion_gate_loss(self, batch: Mapping[str, Any], logits: torch.Tensor) -> torch.Tensor:
        """Binary cross-entropy of the motion gate's logits (B, N) against whether each point of the
        training trace moves (``flow.moving_threshold``); mean over points."""
        _, moving = self.trace_ends(batch)
        return F.binary_cross_entropy_with_logits(logits.float(), moving.float())

    def keypoint_places(
        self, batch: Mapping[str, Any], target: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Where supervised keypoints belong, read off the traces: (B, 2, 2) in image fractions — the
        mean u/W, v/H of the ``target`` points (default ``fusion.keypoint_target``: every moving point,
        or ``"lead"``: those
        that travel at least ``fusion.lead_fraction`` of the farthest's 2D distance) at their last valid
        step (the goal), then at step 0 (the object or tool) — and (B,) bool, whether the sample has
        moving points at all. With ``"lead"`` and ``fusion.goal_source="end_effector"``, samples that
        carry the end-effector's track (``has_ee``) give its own end and start instead."""
        end, is_moving = self.trace_ends(batch)
        uvz = batch["uvz"].to(self.device, torch.float32)
        start_uv = uvz[:, :, 0, :2]
        target = self.config.fusion.keypoint_target if target is None else target
        chosen = self.lead_points(batch) if target == "lead" else is_moving
        moving = chosen.float()  # (B, N)
        count = moving.sum(dim=1)
        weight = moving / count.clamp_min(1.0)[:, None]
        goal = (weight[..., None] * end).sum(dim=1)
        start = (weight[..., None] * start_uv).sum(dim=1)
        has = count > 0
        places = torch.stack([goal, start], dim=1)
        if target == "lead" and self.config.fusion.goal_source == "end_effector":
            ee, has_ee = self.end_effector_places(batch)
            if ee is not None:
                places = torch.where(has_ee[:, None, None], ee[..., :2], places)
                has = has | has_ee
        return places, has

    def end_effector_places(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Where the end-effector ends (its last valid step) and starts, from the samples' own track:
        (B, 2, 3) u/W, v/H, z, or None when the batch carries no track, and (B,) bool, which samples do."""
        b = len(batch["valid"])
        if "has_ee" not in batch:
            return None, torch.zeros(b, dtype=torch.bool, device=self.device)
        has_ee = batch["has_ee"].to(self.device)
        ee = batch["ee_uvz"].to(self.device, torch.float32)  # (B, L+1, 3)
        valid = batch["valid"].to(self.device)
        steps = torch.arange(valid.shape[1], device=self.device)
        last = torch.where(valid, steps, torch.zeros_like(steps)).amax(dim=1)  # (B,)
        end = ee[torch.arange(b, device=self.device), last]
        return torch.stack([end, ee[:, 0]], dim=1), has_ee

    def keypoint_loss(self, batch: Mapping[str, Any], keypoints: Keypoints) -> torch.Tensor:
        """Keypoint supervision from the traces themselves (:meth:`keypoint_places`): keypoint 0 at the
        goal, keypoint 1 at the start. ``fusion.keypoint_loss``: squared distance in image fractions
        x 100, or the heatmap divergence of each map; mean over samples with moving points."""
        places, has = self.keypoint_places(batch)
        fc = self.config.fusion
        if fc.keypoint_loss == "heatmap":
            err = heatmap_divergence(keypoints.logits[:, :2], places, fc.keypoint_sigma).sum(-1)
        else:
            err = 100.0 * (keypoints.positions[:, :2] - places).pow(2).sum(-1).sum(-1)
        return torch.where(has, err, torch.zeros_like(err)).sum() / has.sum().clamp_min(1)

    def goal_loss(self, batch: Mapping[str, Any], places: Places, table: Plane | None = None) -> torch.Tensor:
        """Heatmap divergence (``fusion.keypoint_sigma`` cells) of the goal net's two maps from where the
        lead ends and starts (:meth:`keypoint_places` with the lead), summed over the two maps; mean over
        samples whose trace moves. With a via map and the ``table``, plus its divergence from
        :meth:`via_places`, mean over samples that have one."""
        sigma = self.config.fusion.keypoint_sigma
        target, has = self.keypoint_places(batch, "lead")
        err = heatmap_divergence(places.logits[:, :GOAL_PLACES], target, sigma).sum(-1)
        loss = torch.where(has, err, torch.zeros_like(err)).sum() / has.sum().clamp_min(1)
        if places.logits.shape[1] > VIA_PLACE and table is not None:
            via, has_via = self.via_places(batch, table)
            err = heatmap_divergence(places.logits[:, VIA_PLACE : VIA_PLACE + 1], via[:, None], sigma)[:, 0]
            loss = loss + torch.where(has_via, err, torch.zeros_like(err)).sum() / has_via.sum().clamp_min(1)
        if places.depth_maps is not None:
            loss = loss + self.goal_depth_loss(batch, places.depth_maps)
        return loss

    def goal_depth_loss(self, batch: Mapping[str, Any], maps: torch.Tensor) -> torch.Tensor:
        """Smooth L1 (in units of ``GOAL_DEPTH_SCALE_M``) of the goal net's depth maps, read at the
        end-effector's true end and start, from where it really is in depth relative to the depth image;
        mean over samples with its track and depth there (0 without any)."""
        ee, has_ee = self.end_effector_places(batch)
        if ee is None or not bool(has_ee.any()):
            return maps.sum() * 0.0
        image_z = self._depth_at(batch, ee[..., :2])
        ok = has_ee[:, None] & (image_z > 0)  # (B, 2)
        predicted = read_map(maps, ee[..., :2])
        err = F.smooth_l1_loss(
            predicted / GOAL_DEPTH_SCALE_M, (ee[..., 2] - image_z) / GOAL_DEPTH_SCALE_M, reduction="none"
        )
        return torch.where(ok, err, torch.zeros_like(err)).sum() / ok.sum().clamp_min(1)

    def trace_ends(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """Where each training trace ends: (B, N, 2) u/W, v/H at the last valid step, and (B, N) bool,
        whether the point moves (``flow.moving_threshold``)."""
        f = self.config.flow
        uvz = batch["uvz"].to(self.device, torch.float32)
        raw, mask = self.raw_targets(batch)
        moving = moving_points(raw, mask, f.moving_threshold, f.target)
        held, _, _ = hold_after_end(uvz, batch["valid"].to(self.device), batch["visible"].to(self.device))
        return held[:, :, -1, :2], moving

    def lead_points(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """(B, N) bool: the lead — moving points whose 2D distance from start to end is at least
        ``fusion.lead_fraction`` of the farthest moving point's (the end-effector and what it carries)."""
        end, is_moving = self.trace_ends(batch)
        start_uv = batch["uvz"].to(self.device, torch.float32)[:, :, 0, :2]
        travel = torch.where(is_moving, torch.linalg.vector_norm(end - start_uv, dim=-1), 0.0)
        return is_moving & (travel >= self.config.fusion.lead_fraction * travel.amax(dim=1, keepdim=True))

    def endpoint_loss(self, batch: Mapping[str, Any], endpoints: Endpoints) -> torch.Tensor:
        """Heatmap divergence of each query point's end distribution from where its trace ends
        (``fusion.keypoint_sigma`` cells), moving points weighted by ``flow.moving_weight``; with
        ``fusion.endpoint_target="lead"`` moving points outside the lead (:meth:`lead_points`) weigh 0."""
        ends, moving = self.trace_ends(batch)
        err = heatmap_divergence(endpoints.logits, ends, self.config.fusion.keypoint_sigma)  # (B, N)
        weight = torch.where(moving, self.config.flow.moving_weight, 1.0)
        if self.config.fusion.endpoint_target == "lead":
            weight = torch.where(moving & ~self.lead_points(batch), 0.0, weight)
        return (weight * err).sum() / weight.sum()

    @torch.no_grad()
    def locate(self, batch: Mapping[str, Any]) -> Located:
        """What the model locates in an observation: keypoints (B, K, 2) and expected ends (B, N, 2), in
        image fractions (each None without its head)."""
        return self._conditions(batch)[3]

    def forward(self, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None = None):
        """Same as :meth:`loss` (so DDP wrappers see a forward)."""
        return self.loss(batch, frozen)

    # ------------------------------------------------------------------ sampling

    def start_points(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """Step 0 of every trace (B, N, 3): the query grid (u/W, v/H) and the input depth there.

        Grid pixels without depth (0) take the median valid depth of their image; samples without
        depth get z = 0.
        """
        image, depth = batch["image"], batch["depth"].to(self.device, torch.float32)
        b, _, h, w = image.shape
        g = self.config.trace.grid_size
        uv = grid_fractions(h, w, g, self.device)[None].expand(b, -1, -1)
        z = sample_grid_depth(depth, g)  # (B, N)
        has_depth = batch["has_depth"].to(self.device)
        flat = depth.reshape(b, -1)
        fill = torch.stack(
            [row[row > 0].median() if bool((row > 0).any()) else row.new_zeros(()) for row in flat]
        )
        z = torch.where(z > 0, z, fill[:, None])
        z = torch.where(has_depth[:, None], z, torch.zeros_like(z))
        return torch.cat([uv, z[..., None]], dim=-1)

    @torch.no_grad()
    def sample(
        self,
        batch: Mapping[str, Any],
        num_samples: int = 1,
        steps: int | None = None,
        solver: str | None = None,
        guidance_scale: float | None = None,
        seed: int | Sequence[int] | None = None,
        frozen: Mapping[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Absolute traces (B, num_samples, N, L+1, 3) from the query grid, the depth there and the
        sampled, denormalised targets (summed increments, or displacements from step 0).

        ``seed``: one int seeds the whole batch's noise; a sequence of B ints seeds each observation's own
        noise, so observation i gets the same traces as a batch of one with ``seed[i]`` (dynamic batching).

        Encoders run once; with ``guidance_scale != 1`` the conditional and null branches run in one
        batched decoder call per evaluation: v = v_null + s (v_cond - v_null). dt = 1 / steps.
        ``solver``: a name of :data:`tracegen.model.samplers.SAMPLERS` or a sampler instance. Runs
        :meth:`tracegen.model.pipeline.TraceGenPipeline.sample` (without its text cache).
        Samples without depth return z = 0 everywhere.
        """
        from tracegen.model.pipeline import TraceGenPipeline

        pipe = TraceGenPipeline(self, text_cache=False)
        return pipe.sample(batch, num_samples, steps, solver, guidance_scale, seed, frozen)

    def predict(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        instruction: str,
        K: np.ndarray | None = None,
        num_samples: int = 1,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int | None = None,
        track_only: bool = False,
    ) -> list[Trace]:
        """One RGB(-D) observation + instruction -> ``num_samples`` :class:`Trace` objects.

        rgb: (H, W, 3) uint8 (or float in [0, 1]). depth: (H, W) metres with 0 or NaN = missing, or None
        (then the traces are 2D: ``has_depth=False``, z = 0). K: (3, 3) intrinsics in pixels, stored in
        the traces' metadata. Predicted z is kept at least ``config.min_predicted_depth`` metres.
        ``track_only`` (``fusion.ee_track``): one trace with the end-effector's track and no sampled grid,
        without the decoder (:func:`tracegen.model.pipeline.track_only_trace`).
        """
        from tracegen.model.pipeline import TraceGenPipeline

        pipe = TraceGenPipeline(self, text_cache=False)
        return pipe.predict(
            rgb, depth, instruction, K, num_samples, steps, sampler, guidance, seed, track_only=track_only
        )

    # ------------------------------------------------------------------ checkpoints

    def checkpoint_state(self) -> dict[str, torch.Tensor]:
        """The state dict without frozen pretrained backbones (what ``model.safetensors`` holds)."""
        prefixes = tuple(self.frozen_prefixes())
        return {k: v for k, v in self.state_dict().items() if not k.startswith(prefixes)}

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` + ``model.safetensors`` (trainable weights only) into ``directory``."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu().contiguous().clone() for k, v in self.checkpoint_state().items()}
        metadata = {
            "format": "pt",
            "tracegen_checkpoint_format": str(CHECKPOINT_FORMAT),
            "tracegen_config_sha256": config_digest(self.config),
        }
        with atomic_path(directory / WEIGHTS_NAME) as tmp:
            save_file(state, str(tmp), metadata=metadata)
        data = {
            "_class_name": type(self).__name__,
            "_tracegen_checkpoint_format": CHECKPOINT_FORMAT,
            **config_lib.to_dict(self.config),
        }
        with atomic_path(directory / CONFIG_NAME) as tmp:
            tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        from tracegen.model.card import write_model_card

        write_model_card(directory, self.config)
        return directory

    @classmethod
    def from_pretrained(
        cls,
        directory: str | Path,
        overrides: Sequence[str] = (),
        backbones: Mapping[str, nn.Module] | None = None,
        tokenizer: Any = None,
        device: str | torch.device = "cpu",
    ) -> TraceGen:
        """Load a checkpoint written by :meth:`save_pretrained`; frozen backbones come from their sources.

        ``overrides`` (``["rgb_primary.source=/models/dinov3"]``) are applied after the config/weights
        check, e.g. to point at moved encoder folders. Pickle files are refused; weights whose config
        differs from ``config.json`` or whose tensors do not match the architecture raise ConfigError.
        """
        from safetensors import SafetensorError, safe_open

        from tracegen.model.hub import resolve_checkpoint

        directory = resolve_checkpoint(directory)  # a folder, or a Hub id (offline: the local cache)
        if not directory.is_dir():
            raise InputError(f"{directory}: checkpoint folder not found")
        weights = directory / WEIGHTS_NAME
        if not weights.is_file():
            pickles = sorted(p.name for p in directory.iterdir() if p.suffix in PICKLE_SUFFIXES)
            if pickles:
                raise InputError(
                    f"{directory}: refusing to load pickle file(s) {pickles}; only {WEIGHTS_NAME} is read"
                )
            raise InputError(f"{directory}: no {WEIGHTS_NAME}")
        config_path = directory / CONFIG_NAME
        if not config_path.is_file():
            raise InputError(f"{directory}: no {CONFIG_NAME}")
        try:
            data = json.loads(config_path.read_text(encoding="utf-8"))
        except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
            raise ConfigError(f"{config_path}: not valid JSON ({err})") from None
        if not isinstance(data, dict) or data.get("_class_name") != cls.__name__:
            raise ConfigError(f"{config_path}: not a {cls.__name__} checkpoint config")
        if int(data.get("_tracegen_checkpoint_format", 0)) > CHECKPOINT_FORMAT:
            raise ConfigError(f"{config_path}: checkpoint format is newer than this tracegen")
        stored = {k: v for k, v in data.items() if not k.startswith("_")}
        config = config_lib.from_dict(TraceGenConfig, stored, where=str(config_path))
        try:
            with safe_open(str(weights), framework="pt", device="cpu") as handle:
                meta = handle.metadata() or {}
                state = {key: handle.get_tensor(key) for key in handle.keys()}
        except (SafetensorError, OSError) as err:
            raise InputError(f"{weights}: cannot read safetensors ({err})") from None
        digest = meta.get("tracegen_config_sha256")
        if digest is not None and digest != config_digest(stored):
            raise ConfigError(
                f"{directory}: {CONFIG_NAME} does not match the config the weights were saved with"
            )
        if overrides:
            config = config_lib.apply_overrides(config, overrides)
        model = cls(config, backbones=backbones, tokenizer=tokenizer)
        expected = model.checkpoint_state()
        missing = sorted(set(expected) - set(state))
        unexpected = sorted(set(state) - set(expected))
        wrong = sorted(
            k for k in set(expected) & set(state) if tuple(expected[k].shape) != tuple(state[k].shape)
        )
        if missing or unexpected or wrong:
            raise ConfigError(
                f"{directory}: weights do not match the model config: missing {missing[:3]}, unexpected "
                f"{unexpected[:3]}, wrong shape {wrong[:3]} ({len(missing)}/{len(unexpected)}/{len(wrong)})"
            )
        model.load_state_dict(state, strict=False)
        return model.to(device)
