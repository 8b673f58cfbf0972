"""Typed configuration of TraceForge: one frozen dataclass per stage, grouped in :class:`ForgeConfig`.

Presets: ``default`` (384-pixel working size, the paper's 20x20 grid and 32-step horizon), ``tiny``
(small and fast, for tests and smoke runs) and ``paper`` (518-pixel working size as the authors' VGGT
resolution). Override any field with ``key=value`` (``tracking.window_frames=32``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar, Literal

from tracegen import config as config_lib
from tracegen import validate
from tracegen.trace import TraceSpec

P, NN, FR = validate.POSITIVE, validate.NONNEGATIVE, validate.FRACTION
Rules = dict[str, str]

DepthBackendName = Literal["auto", "sensor", "rgbd-odometry", "monocular", "none"]
TrackerName = Literal["lk", "cotracker3"]


@dataclass(frozen=True)
class SamplingConfig:
    """How source frames are sampled and resized.

    target_fps: frames are subsampled to about this rate (stride = round(fps / target_fps), >= 1);
        None keeps every frame.
    max_side: the longer image side is resized to at most this many pixels (K is scaled with it).
    max_frames: hard cap on frames read per episode (None: no cap); long videos are streamed anyway.
    """

    target_fps: float | None = 10.0
    max_side: int = 384
    max_frames: int | None = None
    RANGES: ClassVar[Rules] = {"*": P}


@dataclass(frozen=True)
class ChunkingConfig:
    """Event chunking (paper §3.1): by labelled events when the source has them, else by motion.

    use_events: split by the source's start/end event labels when present.
    by_motion: without labels, drop spans with negligible motion and split at long pauses.
    analysis_side: longer side (pixels) of the small frames used to measure motion.
    grid_size: points per side of the motion-probe grid.
    still_threshold: per-frame motion (fraction of the image diagonal, after removing a global
        homography, i.e. camera motion) below which a frame counts as still.
    motion_percentile: percentile of point displacements taken as the frame's motion.
    pause_frames: a run of at least this many still (sampled) frames splits chunks.
    min_chunk_frames: chunks shorter than this (sampled frames) are dropped as negligible.
    margin_frames: still frames kept on each side of a moving span.
    """

    use_events: bool = True
    by_motion: bool = True
    analysis_side: int = 160
    grid_size: int = 16
    still_threshold: float = 0.002
    motion_percentile: float = 90.0
    pause_frames: int = 10
    min_chunk_frames: int = 4
    margin_frames: int = 2
    RANGES: ClassVar[Rules] = {"*": P, "still_threshold": NN, "margin_frames": NN}


@dataclass(frozen=True)
class OcclusionConfig:
    """Occlusion-aware LK (``tracking.occlusion``): lost points are looked for again, flat ones kept.

    enabled: False gives the previous chained frame-to-frame LK (points lost for good; the "before" row).
    Each frame, visible textured points follow chained LK with the forward-backward check
    (``tracking.fb_threshold``); lost points are predicted (the camera's motion) and looked for again
    by LK from their query-frame patch; flat points move with their textured neighbours or stay while
    the scene is still. See ``tracegen.forge.tracking.lk``.
    dense_preset: OpenCV DIS preset (0 ultrafast, 1 fast, 2 medium) of the dense flow that predicts
        each point's next position (the chained LK's start, the camera's frame-to-frame motion).
    dense_fb_px: dense-flow steps whose forward-backward error exceeds this (pixels) do not count
        towards the camera's motion.
    reacquire_radius_px: a lost point may be re-found at most this far from its predicted position.
    reacquire_every: lost points are looked for every this many frames (fewer LK searches).
    patch: side (pixels, odd) of the patch compared with the query frame's patch (appearance check).
    min_ncc: a lost textured point is re-found only where the patch's normalised cross-correlation with
        its query patch is at least this.
    texture_std: query patches with a grey-level standard deviation below this are flat: LK cannot
        measure them; they are checked by ``max_flat_difference`` instead of ``min_ncc``.
    max_flat_difference: a flat point is visible only where its patch differs from the query patch by
        at most this mean absolute grey level.
    flat_neighbours / flat_neighbour_radius / flat_min_neighbours / flat_max_spread_px: a flat patch
        shows no evidence of where it moved, so a flat point moves like its textured neighbours: of
        its ``flat_neighbours`` nearest textured grid points within ``flat_neighbour_radius`` (fraction of
        the longer image side), those measured in this frame (at least ``flat_min_neighbours``) must
        agree on the displacement within ``flat_max_spread_px``, and it moves by their median.
    flat_max_shift_px: otherwise a flat point is visible only within this many pixels of its query
        pixel, and only while the camera's estimated motion there (the dominant similarity of the
        textured points) stays as small (a still region of a still scene).
    chain_appearance_check / chain_min_ncc: also require visible textured points to keep an NCC of at
        least ``chain_min_ncc`` with their query patch. Off by default: it cuts sliding on textured
        synthetic scenes (95th-percentile error 3.3 -> 1.5 px) but loses gripper points whose
        surroundings change, which makes the end-effector traces of the 128-pixel training data worse
        (``benchmarks/forge_accuracy.py``, demo rows).
    still_hold: a textured point whose query patch still matches the frame at its query pixel (the
        ``hold_quantile`` of the patch's absolute grey differences, 1 = the largest, within the frame's
        noise) is held there: it has not moved, whatever chained LK says (LK drifts on weak texture and
        beside moving arms). The noise of frame t is the ``hold_noise_percentile`` of that difference
        at the accepted tracked positions of the textured points (so a moving camera holds nothing),
        times ``hold_noise_factor``, clipped to [``hold_min_difference``, ``hold_max_difference``] grey
        levels; a point whose tracked position matches its query patch
        better than its query pixel by more than ``hold_margin`` times that limit is not held (it
        moved; a smaller margin lets the sub-pixel smoothing of an interpolated patch release still
        points).
    hold_max_camera_px: points are held only in frames where the dominant similarity of the tracked
        textured points (query frame -> this frame; the camera's motion) moves them by at most this
        many pixels (median): under a moving camera, edges along the motion and flat-shaded surfaces
        look unchanged at their query pixels (the hand-held simulated renders).
    flat_still_at_query: a flat point kept because the scene around it is still stays at its query
        pixel (False: at its dense-flow prediction, which wanders by up to ``flat_max_shift_px``).
    flat_follow_min_px: a flat point whose scene is still (the ``flat_max_shift_px`` test) follows its
        agreeing textured neighbours only once their median displacement reaches this many pixels;
        smaller agreed displacements are their chained LK's slide on weak texture (the white table of
        the human coffee pour), which the flat point copied frame by frame. 0 gives the previous
        behaviour (neighbour agreement always wins).
    """

    enabled: bool = True
    dense_preset: int = 1
    dense_fb_px: float = 1.0
    reacquire_radius_px: float = 8.0
    reacquire_every: int = 1
    patch: int = 9
    min_ncc: float = 0.8
    texture_std: float = 1.5
    max_flat_difference: float = 16.0
    flat_neighbours: int = 8
    flat_neighbour_radius: float = 0.15
    flat_min_neighbours: int = 3
    flat_max_spread_px: float = 1.0
    flat_max_shift_px: float = 1.5
    chain_appearance_check: bool = False
    chain_min_ncc: float = 0.4
    still_hold: bool = True
    hold_noise_percentile: float = 25.0
    hold_noise_factor: float = 2.0
    hold_min_difference: float = 0.5
    hold_max_difference: float = 12.0
    hold_margin: float = 1.0
    hold_quantile: float = 1.0
    hold_max_camera_px: float = 0.5
    flat_still_at_query: bool = True
    flat_follow_min_px: float = 1.0
    RANGES: ClassVar[Rules] = {"*": P, "dense_preset": NN, "hold_margin": NN, "flat_follow_min_px": NN}


@dataclass(frozen=True)
class TrackingConfig:
    """Point tracking (paper §3.2).

    backend: ``lk`` (OpenCV pyramidal Lucas-Kanade, offline default) or ``cotracker3`` (optional).
    window_frames: sampled frames tracked forward from each query frame (the raw trace length).
    min_window_frames: windows shorter than this (at the end of a chunk) are skipped.
    query_stride: a query frame every this many sampled frames of a chunk.
    max_queries_per_chunk: at most this many query frames from a chunk's start (0: no limit; 1: the
        chunk's first frame only, where a policy queries the model at the start of a task).
    lk_window: LK search window side (pixels); lk_levels: pyramid levels above the base.
    fb_threshold: forward-backward error (pixels) above which a point becomes invisible.
    lk_max_iterations / lk_epsilon: LK termination criteria.
    lk_min_eigen: OpenCV's minEigThreshold; lower keeps weakly textured points (status failures).
    cotracker_checkpoint: local CoTracker3 checkpoint (.pth) for the optional backend.
    cotracker_repo: local clone of facebookresearch/co-tracker for torch.hub (source="local").
    device: the torch device of the CoTracker3 backend (LK runs on the CPU).
    occlusion: occlusion-aware LK (:class:`OcclusionConfig`).
    """

    backend: TrackerName = "lk"
    window_frames: int = 48
    min_window_frames: int = 8
    query_stride: int = 5
    max_queries_per_chunk: int = 0
    lk_window: int = 21
    lk_levels: int = 3
    fb_threshold: float = 1.0
    lk_max_iterations: int = 30
    lk_epsilon: float = 0.01
    lk_min_eigen: float = 1e-5
    cotracker_checkpoint: str = ""
    cotracker_repo: str = ""
    device: str = "cpu"
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    RANGES: ClassVar[Rules] = {"*": P, "max_queries_per_chunk": NN, "lk_levels": NN, "lk_min_eigen": NN}


@dataclass(frozen=True)
class OdometryConfig:
    """rgbd-odometry: per-frame camera pose from tracked points and depth (Kabsch RANSAC, then PnP).

    num_features: extra Shi-Tomasi corners tracked with the grid for pose estimation.
    ransac_iterations: Kabsch hypotheses (3-point samples) per frame.
    inlier_abs_m / inlier_rel: a 3D correspondence is an inlier if its residual is below
        max(inlier_abs_m, inlier_rel * depth).
    pnp_reprojection_px: PnP RANSAC inlier threshold (pixels); pnp_refine: refine the Kabsch pose by
        PnP on its inliers (lower reprojection error, but on noise-free synthetic depth it makes the
        translation worse: 2.3 vs 0.7 cm, so it is off by default; see benchmarks/forge_accuracy.py).
    min_inliers: fewer inliers than this and the frame's pose counts as failed.
    max_failed_fraction: windows with more failed frames than this are rejected.
    seed: RANSAC random seed (deterministic results).
    """

    num_features: int = 300
    ransac_iterations: int = 256
    inlier_abs_m: float = 0.005
    inlier_rel: float = 0.01
    pnp_reprojection_px: float = 1.0
    pnp_refine: bool = False
    min_inliers: int = 12
    max_failed_fraction: float = 0.25
    seed: int = 0
    RANGES: ClassVar[Rules] = {"*": P, "max_failed_fraction": FR, "seed": NN, "num_features": NN}


@dataclass(frozen=True)
class MonocularConfig:
    """Learned monocular depth through ``transformers`` (``AutoModelForDepthEstimation``).

    model: a Hugging Face id or local folder (Depth Anything V2 metric models, e.g.
        ``depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf``).
    input_side: network input side (multiple of 14 for DINOv2 backbones).
    metric: the model predicts metres (metric head); relative models are refused.
    device / batch_size: inference device and frames per forward pass.
    """

    model: str = "depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf"
    input_side: int = 518
    metric: bool = True
    device: str = "cpu"
    batch_size: int = 4
    RANGES: ClassVar[Rules] = {"*": P}


@dataclass(frozen=True)
class CameraMotionConfig:
    """Camera-motion estimation only where the camera moves (``depth_pose.camera_motion``).

    detect_still: a window whose tracked points mostly stay put counts as seen by a still camera; its
        camera motion is not estimated (identity poses / no homography), so moving arms and hands can
        no longer be mistaken for camera motion. Recorded per sample as ``camera_motion: still``.
    still_shift: a point stays put if it moves less than this fraction of the image's longer side from
        its query pixel (0.002: 0.5 px at 256 px).
    still_min_fraction: the camera is still if in every frame at least this fraction of the points
        visible in the query frame and that frame stays put.
    background_only: where the camera moves, estimate it from background points only: points that fit
        the per-frame RANSAC model (homography or rigid motion) in fewer than
        ``background_min_inlier_fraction`` of the frames where they are seen are moving-region points
        and are excluded, and the model is fitted again on the rest (``camera_motion: estimated``).
    """

    detect_still: bool = True
    still_shift: float = 0.002
    still_min_fraction: float = 0.3
    background_only: bool = True
    background_min_inlier_fraction: float = 0.5
    RANGES: ClassVar[Rules] = {"*": P, "still_min_fraction": FR, "background_min_inlier_fraction": FR}


@dataclass(frozen=True)
class StaticHoldConfig:
    """Static points held in 3D where depth and camera poses are known (``depth_pose.static_hold``,
    ``tracegen.forge.static_hold``).

    A trace is expressed in the query camera, so a static scene point's trace is its query position
    (u0, v0, z0) at every step. For each grid point and frame t the *static hypothesis* back-projects
    the query pixel with the query depth, projects it into frame t (pose, K) -> pixel p_t and expected
    depth d_t, and holds where p_t lies inside the image, the observed depth at p_t agrees with d_t
    (the occlusion test: an occluder in front, or the background seen where a moved object was,
    rejects it) and frame t's patch at p_t still looks like the query patch. Where it holds, a point
    the tracker lost, or tracked to a position whose patch matches no better, becomes static at t
    (visible, at p_t; the lift then gives it exactly its query position); elsewhere the tracker's
    result stays. Sim check (``benchmarks/forge_accuracy.py``, docs/forge.md): hand-held visible
    recall 33 -> 91 % with sensor poses (83 % estimated), moving-point errors unchanged with sensor
    poses.

    enabled: run the stage (backends with depth: ``sensor``, ``rgbd-odometry``, ``monocular``).
    depth_abs_m / depth_rel: the observed depth agrees with d_t if within max(depth_abs_m,
        depth_rel * d_t).
    depth_radius_px: the observed depth is the one within this many pixels of p_t's nearest pixel
        that is closest to d_t (0, the default: the nearest pixel only; 1 held 3-6x more points that
        were in fact occluded on the sim renders, for no gain in recall).
    patch: side (pixels, odd) of the grey patches compared with the query patch.
    texture_std: query patches with a grey-level standard deviation below this are flat (as
        ``tracking.occlusion.texture_std``): their patch shows no position, only a grey level.
    max_flat_difference: a flat point's static hypothesis needs the patch at p_t within this mean
        absolute grey difference of its query patch (the tracker's flat-point rule).
    min_ncc: a textured point's static hypothesis needs a normalised cross-correlation of at least
        this between the patch at p_t and its query patch.
    near_px: a visible point tracked within this many pixels of p_t becomes static unless the patch
        at p_t differs from the query patch (mean absolute grey difference) by more than ``margin``
        more than at the tracked position (tracker lag on flat, aliased texture makes both look alike).
    far_margin / far_ratio: a visible point tracked farther than ``near_px`` from p_t (it may be
        moving) becomes static where the patch at p_t matches clearly better (by more than
        ``far_margin`` grey levels and by the factor ``far_ratio``), or no worse (``margin``) while
        its context patch at p_t matches (below).
    latch_moved: once the observed depth at p_t lies behind d_t (the point's surface has gone: a
        moved arm or object shows the background) or the tracker clearly follows the (textured) point
        away (its patch matches better there than at p_t, by more than ``margin``), the point is not
        held again later in the window.
    context_patch / max_context_difference: a point the tracker lost, or tracked far from p_t, is
        held only where the larger patch (``context_patch`` pixels, 0: off) around p_t differs from
        the query's by at most ``max_context_difference`` mean absolute grey levels: the edges of a
        moving, flat-shaded arm show there even where the point's own patch is flat (sim: halves the
        frozen arm points; fixed-camera moving-point error 1.86 -> 1.79 cm).
    guard_release: after a static step, a tracked position farther than ``near_px`` from p_t that
        the tracker does not clearly follow is its lag, not motion: the point is invisible there
        instead of jumping back to it (the jumps added false motion to the speed retargeting).
    """

    enabled: bool = True
    depth_abs_m: float = 0.01
    depth_rel: float = 0.02
    depth_radius_px: int = 0
    patch: int = 9
    texture_std: float = 1.5
    max_flat_difference: float = 16.0
    min_ncc: float = 0.8
    near_px: float = 3.0
    margin: float = 1.0
    far_margin: float = 4.0
    far_ratio: float = 0.5
    latch_moved: bool = True
    context_patch: int = 21
    max_context_difference: float = 4.0
    guard_release: bool = True
    RANGES: ClassVar[Rules] = {
        "*": P,
        "depth_radius_px": NN,
        "margin": NN,
        "far_margin": NN,
        "context_patch": NN,
    }


@dataclass(frozen=True)
class DepthPoseConfig:
    """Depth and camera-pose backend (paper §3.2).

    backend: ``auto`` (sensor depth + given poses -> sensor; sensor depth without poses ->
        rgbd-odometry; no depth -> none), ``sensor``, ``rgbd-odometry``, ``monocular`` (learned depth,
        then odometry), ``none`` (2D-only traces, has_depth False).
    assume_static_camera: with ``sensor`` and no poses in the source, treat the camera as fixed.
    fov_deg: vertical field of view assumed when a source has no intrinsics.
    depth_range_m: plausible depth range; a source whose median depth falls outside it is refused
        (that is the usual sign of a wrong depth unit).
    min_valid_depth_fraction: query frames with less valid depth than this are rejected.
    compensate_2d: for 2D-only traces, remove camera motion with a RANSAC homography.
    homography_smoothing: moving-average window (frames) over the homographies' corner motion
        (1 = off, the default: on the hand-held teddy video the frame-to-frame variation is mostly real
        camera shake, and smoothing it leaves the shake in the compensated tracks).
    camera_motion: still-camera detection and background-only estimation (:class:`CameraMotionConfig`).
    static_hold: static points held in 3D once depth and poses are known (:class:`StaticHoldConfig`).
    """

    backend: DepthBackendName = "auto"
    assume_static_camera: bool = True
    fov_deg: float = 60.0
    depth_range_m: tuple[float, float] = validate.PLAUSIBLE_DEPTH_M
    min_valid_depth_fraction: float = 0.3
    compensate_2d: bool = True
    homography_smoothing: int = 1
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    monocular: MonocularConfig = field(default_factory=MonocularConfig)
    camera_motion: CameraMotionConfig = field(default_factory=CameraMotionConfig)
    static_hold: StaticHoldConfig = field(default_factory=StaticHoldConfig)
    RANGES: ClassVar[Rules] = {"*": P, "min_valid_depth_fraction": FR}

    def __post_init__(self) -> None:
        low, high = self.depth_range_m
        if not low < high:
            raise ValueError(f"depth_range_m: expected low < high, got {list(self.depth_range_m)}")


@dataclass(frozen=True)
class LiftConfig:
    """Lift, align, retarget (paper §3.2-3.4).

    compensate_camera: express every step in the query camera (world -> reference uvz); False
        keeps each frame's own camera (no compensation; for comparisons only).
    min_valid_steps: windows whose retargeted trace has fewer valid steps are rejected (static);
        the authors' loader drops <= 3.
    min_visible_fraction: windows where fewer points stay visible over half the window are rejected.
    depth_jump_check: with it, a step whose sampled depth differs from the point's last good depth
        by more than max(max_depth_jump_m, max_depth_jump_rel * depth) keeps the last good depth and
        is marked invisible. It removes points that slip across an object's edge (sim: mean 3D error
        1.7 -> 0.6 cm) but also freezes the depth of some fast-moving gripper points (EE error
        0.3 -> 3 cm) when depth is sampled at the pixel itself. With ``depth_radius_px`` (surface-
        following depth) it only flags what really jumps (occlusion by the arm, lost edges), and the
        speed retargeting ignores those steps, so it is on by default.
    depth_radius_px: depth of a tracked point at a later frame is the valid depth within this many
        pixels of its pixel that is nearest to its depth one frame earlier, so points on an object's rim
        keep the object's depth (``tracegen.forge.lift.sample_depth_continuous``); 0: the pixel itself.
    """

    compensate_camera: bool = True
    min_valid_steps: int = 4
    min_visible_fraction: float = 0.1
    depth_jump_check: bool = True
    max_depth_jump_m: float = 0.05
    max_depth_jump_rel: float = 0.1
    depth_radius_px: int = 2
    RANGES: ClassVar[Rules] = {"*": NN, "min_visible_fraction": FR, "min_valid_steps": P}


@dataclass(frozen=True)
class InstructionConfig:
    """Instructions (paper §3.1, appendix A).

    backend: ``offline`` (from source labels and metadata) or ``vlm`` (OpenAI-compatible endpoint).
    base_url: e.g. ``https://api.openai.com/v1``, ``http://localhost:8000/v1`` (vLLM),
        ``http://localhost:11434/v1`` (Ollama), ``http://localhost:1234/v1`` (LM Studio).
    model: the served model name.  api_key_env: environment variable holding the key (may be unset).
    response_format: ``json_schema`` (structured outputs), ``json_object`` or ``none``.
    num_frames: frames sampled from the start, middle and end of a chunk.
    image_side: frames are downscaled to this longer side before upload.
    max_retries / backoff_s / backoff_max_s: retries with exponential backoff.
    timeout_s: HTTP timeout.  temperature / max_tokens: sampling settings.
    cache_dir: response cache folder ("" = ``<output>/.vlm_cache``).
    word_limits: per style (imperative, step-by-step, casual).
    fallback_offline: when the VLM fails after retries, use offline instructions (and report it).
    default_instruction: last resort when a source has no label at all.
    """

    backend: Literal["offline", "vlm"] = "offline"
    base_url: str = "http://localhost:8000/v1"
    model: str = "gpt-4o-mini"
    api_key_env: str = "OPENAI_API_KEY"
    response_format: Literal["json_schema", "json_object", "none"] = "json_schema"
    num_frames: int = 3
    image_side: int = 384
    max_retries: int = 3
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    timeout_s: float = 60.0
    temperature: float = 0.2
    max_tokens: int = 400
    cache_dir: str = ""
    word_limits: tuple[int, int, int] = (10, 20, 15)
    fallback_offline: bool = True
    default_instruction: str = "Can you move the robot gripper or human hand to solve the task?"
    RANGES: ClassVar[Rules] = {"*": P, "max_retries": NN, "backoff_s": NN, "backoff_max_s": NN}
    RANGES["temperature"] = NN


@dataclass(frozen=True)
class WriterConfig:
    """Parquet shards (docs/data-format.md §3).

    rows_per_shard: a shard is flushed once it holds at least this many rows (whole episodes only).
    compression: Parquet codec.  depth_mm_max: depth above 65.535 m saturates in the 16-bit PNG.
    """

    rows_per_shard: int = 512
    compression: Literal["zstd", "snappy", "gzip", "brotli", "lz4", "none"] = "zstd"
    RANGES: ClassVar[Rules] = {"*": P}


@dataclass(frozen=True)
class ForgeConfig:
    """Everything TraceForge needs besides the inputs and the output folder."""

    trace: TraceSpec = field(default_factory=TraceSpec)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    chunking: ChunkingConfig = field(default_factory=ChunkingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    depth_pose: DepthPoseConfig = field(default_factory=DepthPoseConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    instructions: InstructionConfig = field(default_factory=InstructionConfig)
    writer: WriterConfig = field(default_factory=WriterConfig)


def default_config() -> ForgeConfig:
    return ForgeConfig()


def tiny_config() -> ForgeConfig:
    """Small and fast: 8x8 grid, 8 steps, 96-pixel frames (tests, smoke runs)."""
    base = ForgeConfig()
    return replace(
        base,
        trace=TraceSpec(grid_size=8, horizon=8),
        sampling=replace(base.sampling, max_side=96, target_fps=None),
        tracking=replace(base.tracking, window_frames=12, min_window_frames=4, query_stride=4, lk_window=15),
        chunking=replace(base.chunking, analysis_side=96, pause_frames=6, min_chunk_frames=3),
        depth_pose=replace(base.depth_pose, odometry=replace(base.depth_pose.odometry, num_features=120)),
        lift=replace(base.lift, min_valid_steps=2),
        writer=replace(base.writer, rows_per_shard=16),
    )


def paper_config() -> ForgeConfig:
    """The authors' resolution (518-wide frames) and a longer tracking window."""
    base = ForgeConfig()
    return replace(
        base,
        sampling=replace(base.sampling, max_side=518),
        tracking=replace(base.tracking, window_frames=64),
    )


PRESETS = {"default": default_config, "tiny": tiny_config, "paper": paper_config}


def resolve_config(
    name_or_path: str | Path = "default", overrides: tuple[str, ...] | list[str] = ()
) -> ForgeConfig:
    """A preset name or YAML file, then ``key=value`` overrides."""
    return config_lib.resolve(ForgeConfig, PRESETS, name_or_path, list(overrides))


def with_overrides(config: ForgeConfig, **sections: dict[str, Any]) -> ForgeConfig:
    """``config`` with some fields of named sections replaced (``tracking={"backend": "lk"}``)."""
    return replace(
        config, **{name: replace(getattr(config, name), **values) for name, values in sections.items()}
    )
