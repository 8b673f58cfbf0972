"""TraceForge end to end: episodes -> chunks -> windows -> tracks -> 3D lift -> retargeted traces ->
Parquet shards, on one process, local worker processes (``workers``) or Ray (``engine="ray"``).

Per episode (:class:`EpisodeForger`): frames are streamed once for motion chunking (when the
source has no event labels) and once for tracking; a bounded buffer of ``tracking.window_frames``
frames feeds one window per query frame, so memory does not grow with video length. Every window
either becomes one observation-trace-language row or a counted rejection reason. Any
:class:`~tracegen.errors.TracegenError` while reading an episode fails that episode only: no rows
of it are written, and the run goes on (the summary reports it).
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.errors import BackendUnavailableError, ConfigError, InputError, TracegenError
from tracegen.forge.chunking import Chunk, analysis_gray, chunks_from_events, chunks_from_motion, frame_motion
from tracegen.forge.config import ForgeConfig
from tracegen.forge.depth_pose import resolve_backend
from tracegen.forge.depth_pose.camera_motion import background_mask, is_still
from tracegen.forge.depth_pose.odometry import estimate_poses
from tracegen.forge.episode import Episode, EpisodeRef, Frame
from tracegen.forge.instructions import InstructionGenerator
from tracegen.forge.lift import lift_2d, lift_with_depth
from tracegen.forge.ray_engine import RayEngineConfig, RayRunStats, iter_ray_results
from tracegen.forge.sources import open_episode
from tracegen.forge.tracking import make_tracker
from tracegen.forge.tracking.base import TrackResult
from tracegen.forge.writer import DatasetWriter, make_row
from tracegen.trace import Trace, TraceMeta, query_grid, sample_depth_at

WHOLE_EPISODE = 1 << 62
MIN_HOMOGRAPHY_POINTS = 8
STAGES = ("decode", "chunking", "tracking", "depth_pose", "lift_retarget", "instructions", "encode")


@dataclass
class EpisodeResult:
    """What one episode produced: rows, rejected windows by reason, timings, or an error."""

    episode_id: str
    kind: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    frames: int = 0
    windows: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    instruction_sources: dict[str, int] = field(default_factory=dict)
    instruction_errors: list[str] = field(default_factory=list)
    backend: str = ""


MAX_HOMOGRAPHY_AREA_RATIO = 2.0
"""A camera-motion homography may scale the image area by at most this factor (or its inverse)."""


def plausible_homography(H: np.ndarray, size: tuple[int, int]) -> bool:
    """True if ``H`` maps the image to a convex quadrilateral of similar area, in front of the camera."""
    w, h = size
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float)
    mapped = corners @ H.T
    if not np.isfinite(mapped).all() or (mapped[:, 2] <= 0).any():
        return False
    quad = mapped[:, :2] / mapped[:, 2:3]
    edges = np.roll(quad, -1, axis=0) - quad
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if not ((turns > 0).all() or (turns < 0).all()):
        return False
    area = 0.5 * abs(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1]))
    ratio = area / float((w - 1) * (h - 1))
    return 1.0 / MAX_HOMOGRAPHY_AREA_RATIO <= ratio <= MAX_HOMOGRAPHY_AREA_RATIO


def smooth_homographies(H: np.ndarray, size: tuple[int, int], window: int) -> np.ndarray:
    """Homographies (T, 3, 3) with the image corners' mapped positions averaged over ``window`` frames
    (step 0, the identity, is kept)."""
    import cv2

    if window <= 1 or len(H) < 3:
        return H
    w, h = size
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    mapped = np.stack([cv2.perspectiveTransform(corners[None], Ht)[0] for Ht in H])  # (T, 4, 2)
    half = window // 2
    out = H.copy()
    for t in range(1, len(H)):
        lo, hi = max(1, t - half), min(len(H), t + half + 1)
        target = mapped[lo:hi].mean(axis=0).astype(np.float32)
        out[t] = cv2.getPerspectiveTransform(corners.astype(np.float32), target)
    return out


class StageTimer:
    """Seconds spent per stage (see ``STAGES``)."""

    def __init__(self) -> None:
        self.seconds: Counter[str] = Counter()

    def timed(self, stage: str, iterator: Iterator[Any]) -> Iterator[Any]:
        while True:
            start = time.perf_counter()
            try:
                item = next(iterator)
            except StopIteration:
                self.seconds[stage] += time.perf_counter() - start
                return
            self.seconds[stage] += time.perf_counter() - start
            yield item

    def add(self, stage: str, start: float) -> None:
        self.seconds[stage] += time.perf_counter() - start


class EpisodeForger:
    """Runs every per-episode stage with one :class:`ForgeConfig`."""

    def __init__(self, config: ForgeConfig, cache_dir: str | Path | None = None) -> None:
        self.config = config
        self.tracker = make_tracker(config.tracking)
        self.instructions = InstructionGenerator(config.instructions, cache_dir)
        self._monocular = None
        self._depth_cache: dict[int, np.ndarray] = {}

    # ----- frames

    def _working_size(self, episode: Episode) -> tuple[float, tuple[int, int]]:
        w, h = episode.image_size
        scale = min(1.0, self.config.sampling.max_side / max(w, h))
        return scale, (max(8, round(w * scale)), max(8, round(h * scale)))

    def _stride(self, episode: Episode) -> int:
        target = self.config.sampling.target_fps
        if not target or target <= 0:
            return 1
        return max(1, round(episode.fps / target))

    def _frames(self, episode: Episode, timer: StageTimer) -> Iterator[Frame]:
        """Sampled, resized frames with K scaled to the working size."""
        import cv2

        _, (w, h) = self._working_size(episode)
        size = episode.image_size
        stride = self._stride(episode)
        fallback_K = geometry.intrinsics_from_fov(w, h, np.deg2rad(self.config.depth_pose.fov_deg))
        for frame in timer.timed("decode", episode.iter_frames(self.config.sampling.max_frames)):
            if frame.index % stride:
                continue
            if (frame.rgb.shape[1], frame.rgb.shape[0]) != size:
                raise InputError(
                    f"{episode.episode_id}: frame {frame.index} is "
                    f"{frame.rgb.shape[1]}x{frame.rgb.shape[0]}, "
                    f"expected {size[0]}x{size[1]}"
                )
            start = time.perf_counter()
            rgb = frame.rgb if (w, h) == size else cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA)
            depth = frame.depth
            if depth is not None and (w, h) != size:
                depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
            K = fallback_K if frame.K is None else geometry.scale_intrinsics(frame.K, size, (w, h))
            timer.add("decode", start)
            yield Frame(frame.index, rgb, depth, K, frame.T_world_cam)

    # ----- chunking

    def _chunks(self, episode: Episode, timer: StageTimer) -> tuple[list[Chunk], int]:
        cfg = self.config.chunking
        if cfg.use_events and episode.events:
            return chunks_from_events(episode.events, episode.num_frames), 0
        if not cfg.by_motion:
            return [Chunk(0, WHOLE_EPISODE, "")], 0
        indices: list[int] = []
        motion: list[float] = []
        prev = None
        for frame in self._frames(episode, timer):
            start = time.perf_counter()
            gray = analysis_gray(frame.rgb, cfg.analysis_side)
            motion.append(0.0 if prev is None else frame_motion(prev, gray, cfg))
            indices.append(frame.index)
            prev = gray
            timer.add("chunking", start)
        if len(motion) > 1:
            motion[0] = motion[1]
        return chunks_from_motion(indices, np.asarray(motion), cfg)

    # ----- one window

    def _extra_features(self, rgb0: np.ndarray) -> np.ndarray:
        import cv2

        cfg = self.config.depth_pose.odometry
        gray = cv2.cvtColor(rgb0, cv2.COLOR_RGB2GRAY)
        pts = cv2.goodFeaturesToTrack(gray, maxCorners=cfg.num_features, qualityLevel=0.01, minDistance=5)
        return np.zeros((0, 2)) if pts is None else pts.reshape(-1, 2).astype(np.float64)

    def _homographies(
        self, track: TrackResult, size: tuple[int, int], points: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame homographies (T, 3, 3) to the query frame and a (T,) mask of frames where the fit
        failed or was implausible (those keep the previous frame's homography); ``points`` (M,) bool
        restricts the fits. ``self._homography_fit`` keeps the (T, M) points used and inliers."""
        import cv2

        t_len = track.uv.shape[1]
        out = np.repeat(np.eye(3)[None], t_len, axis=0)
        failed = np.zeros(t_len, bool)
        used = np.zeros((t_len, len(track.uv)), bool)
        inliers = np.zeros_like(used)
        for t in range(1, t_len):
            sel = track.visible[:, 0] & track.visible[:, t]
            if points is not None:
                sel &= points
            H = None
            if sel.sum() >= MIN_HOMOGRAPHY_POINTS:
                H, mask = cv2.findHomography(track.uv[sel, t], track.uv[sel, 0], cv2.RANSAC, 2.0)
                used[t] = sel
                if mask is not None:
                    inliers[t, np.nonzero(sel)[0][mask.ravel() > 0]] = True
            if H is None or not plausible_homography(H, size):
                failed[t] = True
                out[t] = out[t - 1]
            else:
                out[t] = H
        self._homography_fit = (used, inliers)
        return smooth_homographies(out, size, self.config.depth_pose.homography_smoothing), failed

    def _background_homographies(
        self, track: TrackResult, size: tuple[int, int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_homographies`, refitted on the background points when ``background_only``."""
        cm = self.config.depth_pose.camera_motion
        homographies, failed = self._homographies(track, size)
        if cm.background_only:
            used, inliers = self._homography_fit
            background = background_mask(inliers, used, cm.background_min_inlier_fraction)
            if background.sum() >= MIN_HOMOGRAPHY_POINTS:
                homographies, failed = self._homographies(track, size, background)
        return homographies, failed

    def _depth_model(self):
        if self._monocular is None:
            from tracegen.forge.depth_pose.monocular import MonocularDepth

            self._monocular = MonocularDepth(self.config.depth_pose.monocular)
        return self._monocular

    def _predicted_depths(self, frames: Sequence[Frame]) -> np.ndarray:
        """Monocular depth of a window's frames; overlapping windows reuse earlier predictions."""
        first = frames[0].index
        self._depth_cache = {i: d for i, d in self._depth_cache.items() if i >= first}
        todo = [f for f in frames if f.index not in self._depth_cache]
        if todo:
            predicted = self._depth_model().predict(np.stack([f.rgb for f in todo]))
            self._depth_cache.update({f.index: d for f, d in zip(todo, predicted, strict=True)})
        return np.stack([self._depth_cache[f.index] for f in frames])

    def process_window(
        self,
        episode: Episode,
        frames: Sequence[Frame],
        backend: str,
        timer: StageTimer,
        chunk_label: str = "",
    ) -> tuple[Trace | None, str | None, np.ndarray | None]:
        """(retargeted trace, None, query depth) or (None, rejection reason, None) for one window."""
        cfg = self.config
        spec = cfg.trace
        rgb = np.stack([f.rgb for f in frames])
        h, w = rgb.shape[1:3]
        grid = query_grid(w, h, spec.grid_size)
        n = len(grid)
        needs_features = backend in ("rgbd-odometry", "monocular") or (
            backend == "none" and cfg.depth_pose.compensate_2d
        )
        queries = np.concatenate([grid, self._extra_features(rgb[0])]) if needs_features else grid
        start = time.perf_counter()
        track = self.tracker.track(rgb, queries)
        timer.add("tracking", start)
        grid_track = track.subset(slice(0, n))
        K0 = frames[0].K
        meta = TraceMeta(
            image_size=(w, h),
            K=None,
            query_frame=frames[0].index,
            source=episode.source,
            episode=episode.episode_id,
            embodiment=episode.embodiment,
            extra={
                "frames": [f.index for f in frames],
                "fps": episode.fps,
                "chunk": chunk_label,
                "tracker": self.tracker.name,
                "depth_backend": backend,
                "kind": episode.kind,
            },
        )
        start = time.perf_counter()
        query_depth = None
        cm = cfg.depth_pose.camera_motion
        still = backend != "sensor" and cm.detect_still and is_still(track.uv, track.visible, (w, h), cm)
        meta.extra["camera_motion"] = "still" if still else "estimated"
        if backend == "none":
            homographies = None
            if cfg.depth_pose.compensate_2d and not still:
                homographies, failed = self._background_homographies(track, (w, h))
                if failed.mean() > cfg.depth_pose.odometry.max_failed_fraction:
                    timer.add("depth_pose", start)
                    return None, "pose_failed", None
            meta.extra["pose_source"] = (
                "still" if still else "homography" if homographies is not None else "none"
            )
            timer.add("depth_pose", start)
            start = time.perf_counter()
            trace = lift_2d(grid_track, meta, homographies)
        else:
            if backend == "monocular":
                depths = self._predicted_depths(frames)
            else:
                depths = np.stack([f.depth for f in frames]).astype(np.float32)
            K = np.stack([f.K for f in frames])
            meta.K = K0
            meta.extra["K_assumed"] = not episode.has_intrinsics
            d0 = sample_depth_at(depths[0], grid)
            if (np.isfinite(d0) & (d0 > 0)).mean() < cfg.depth_pose.min_valid_depth_fraction:
                timer.add("depth_pose", start)
                return None, "no_query_depth", None
            if backend == "sensor":
                if all(f.T_world_cam is not None for f in frames):
                    poses = np.stack([f.T_world_cam for f in frames])
                    meta.extra["pose_source"] = meta.extra["camera_motion"] = "sensor"
                else:
                    poses = np.repeat(np.eye(4)[None], len(frames), axis=0)
                    meta.extra["pose_source"] = meta.extra["camera_motion"] = "assumed_static"
            elif still:
                poses = np.repeat(np.eye(4)[None], len(frames), axis=0)
                meta.extra["pose_source"] = "still"
            else:
                odo = estimate_poses(track.uv, track.visible, depths, K, cfg.depth_pose.odometry)
                if cm.background_only and odo.used is not None:
                    background = background_mask(odo.inlier_mask, odo.used, cm.background_min_inlier_fraction)
                    if background.sum() >= cfg.depth_pose.odometry.min_inliers:
                        odo = estimate_poses(
                            track.uv, track.visible, depths, K, cfg.depth_pose.odometry, points=background
                        )
                if odo.failed.mean() > cfg.depth_pose.odometry.max_failed_fraction:
                    timer.add("depth_pose", start)
                    return None, "pose_failed", None
                poses = odo.T_world_cam
                meta.extra["pose_source"] = backend
                meta.extra["pose_inliers_median"] = (
                    int(np.median(odo.inliers[1:])) if len(odo.inliers) > 1 else 0
                )
            meta.T_world_cam = poses
            timer.add("depth_pose", start)
            start = time.perf_counter()
            trace = lift_with_depth(
                grid_track,
                depths,
                K,
                poses,
                meta,
                compensate=cfg.lift.compensate_camera,
                max_depth_jump=(cfg.lift.max_depth_jump_m, cfg.lift.max_depth_jump_rel)
                if cfg.lift.depth_jump_check
                else None,
                depth_radius=cfg.lift.depth_radius_px,
            )
            query_depth = depths[0]
        half = max(1, trace.num_steps // 2)
        if (trace.visible[:, :half].all(axis=1)).mean() < cfg.lift.min_visible_fraction:
            timer.add("lift_retarget", start)
            return None, "too_few_visible_points", None
        trace = trace.retargeted(spec)
        timer.add("lift_retarget", start)
        if trace.num_valid < cfg.lift.min_valid_steps:
            return None, "too_few_valid_steps", None
        return trace, None, query_depth

    # ----- one episode

    def forge(self, ref: EpisodeRef) -> EpisodeResult:
        """Every stage for one episode; its failures become ``result.error`` (no rows), so one bad episode
        never stops a run. Only a missing backend or a bad config (which concern every episode) stop it."""
        result = EpisodeResult(ref.episode_id, ref.kind)
        timer = StageTimer()
        self._depth_cache = {}
        try:
            if ref.kind == "released":
                self._forge_released(ref, result, timer)
            else:
                self._forge_frames(ref, result, timer)
        except (BackendUnavailableError, ConfigError):
            raise  # a missing backend or a bad config concerns every episode: stop the run
        except TracegenError as err:
            result.rows = []
            result.error = str(err)
        except Exception as err:  # a damaged file the readers did not foresee: this episode only
            result.rows = []
            text = str(err).strip().splitlines()
            result.error = f"{ref.path}: {type(err).__name__}: {text[0] if text else ''}".rstrip(": ")
        result.seconds = dict(timer.seconds)
        return result

    def _forge_released(self, ref: EpisodeRef, result: EpisodeResult, timer: StageTimer) -> None:
        from tracegen.forge.sources.released import read_instructions, read_released_samples

        folder = Path(ref.path)
        start = time.perf_counter()
        samples = read_released_samples(folder, self.config.trace, ref.source, ref.episode_id)
        timer.add("decode", start)
        existing = read_instructions(folder)
        cfg = self.config.instructions
        from tracegen.forge.instructions import offline_instructions

        instructions = offline_instructions(
            existing, [ref.name], "", cfg.word_limits, cfg.default_instruction
        )
        result.instruction_sources = {"source" if existing else "offline": 1}
        rejected: Counter[str] = Counter()
        start = time.perf_counter()
        for sample in samples:
            result.windows += 1
            if sample.num_points != self.config.trace.num_points:
                rejected["grid_mismatch"] += 1
                continue
            if sample.trace is None or sample.trace.num_valid < self.config.lift.min_valid_steps:
                rejected["too_few_valid_steps"] += 1
                continue
            result.rows.append(
                make_row(
                    sample.trace,
                    sample.rgb,
                    sample.depth,
                    instructions,
                    ref.episode_id,
                    ref.source,
                    str(ref.option("embodiment") or ""),
                )
            )
        timer.add("encode", start)
        result.frames = len(samples)
        result.rejected = dict(rejected)

    def _forge_frames(self, ref: EpisodeRef, result: EpisodeResult, timer: StageTimer) -> None:
        cfg = self.config
        episode = open_episode(ref)
        backend = resolve_backend(cfg.depth_pose, episode)
        result.backend = backend
        chunks, still = self._chunks(episode, timer)
        rejected: Counter[str] = Counter()
        if still:
            rejected["still_frames_dropped"] += still
        if not chunks:
            rejected["no_motion"] += 1
            result.rejected = dict(rejected)
            return
        win = cfg.tracking.window_frames
        stride = cfg.tracking.query_stride
        most = cfg.tracking.max_queries_per_chunk

        def is_query(position: int) -> bool:
            return position % stride == 0 and (most == 0 or position // stride < most)

        keep_thumbs = cfg.instructions.backend == "vlm"
        chunk_rows: list[tuple[Trace, np.ndarray, np.ndarray | None]] = []
        thumbs: list[np.ndarray] = []
        buffer: deque[tuple[int, Frame]] = deque()
        sources: Counter[str] = Counter()

        def run_window(chunk: Chunk) -> None:
            frames = [f for _, f in buffer]
            result.windows += 1
            trace, reason, depth0 = self.process_window(episode, frames, backend, timer, chunk.label)
            if reason is not None:
                rejected[reason] += 1
            else:
                chunk_rows.append((trace, frames[0].rgb, depth0))

        def finish_chunk(chunk: Chunk) -> None:
            while buffer:
                if is_query(buffer[0][0]) and len(buffer) >= cfg.tracking.min_window_frames:
                    run_window(chunk)
                buffer.popleft()
            if chunk_rows:
                start = time.perf_counter()
                labels = [
                    chunk.label if not chunk.label.startswith("motion_") else "",
                    str(episode.metadata.get("task", "")),
                    ref.name,
                ]
                made = self.instructions.generate(thumbs, episode.instructions, labels, episode.embodiment)
                sources[made.source] += 1
                if made.error:
                    result.instruction_errors.append(made.error)
                timer.add("instructions", start)
                start = time.perf_counter()
                for trace, rgb0, depth0 in chunk_rows:
                    result.rows.append(
                        make_row(
                            trace,
                            rgb0,
                            depth0,
                            made.instructions,
                            episode.episode_id,
                            episode.source,
                            episode.embodiment,
                        )
                    )
                timer.add("encode", start)
            chunk_rows.clear()
            thumbs.clear()

        chunk_iter = iter(chunks)
        current: Chunk | None = next(chunk_iter)
        position = 0
        for frame in self._frames(episode, timer):
            result.frames += 1
            while current is not None and frame.index >= current.end:
                if keep_thumbs and buffer:
                    thumbs.append(buffer[-1][1].rgb)  # the chunk's last frame
                finish_chunk(current)
                current = next(chunk_iter, None)
                position = 0
            if current is None:
                break
            if frame.index < current.start:
                continue
            buffer.append((position, frame))
            if keep_thumbs and position % stride == 0:
                thumbs.append(frame.rgb)
            position += 1
            if len(buffer) == win:
                if is_query(buffer[0][0]):
                    run_window(current)
                buffer.popleft()
        if current is not None:
            if keep_thumbs and buffer:
                thumbs.append(buffer[-1][1].rgb)
            finish_chunk(current)
        if result.frames == 0:
            raise InputError(f"{ref.path}: episode has no frames")
        result.rejected = dict(rejected)
        result.instruction_sources = dict(sources)


def forge_episode(config: ForgeConfig, ref: EpisodeRef, cache_dir: str | None = None) -> EpisodeResult:
    """One episode end to end (a top-level function so worker processes and Ray can call it)."""
    return EpisodeForger(config, cache_dir).forge(ref)


def _forge_task(task: tuple[ForgeConfig, EpisodeRef, str | None]) -> EpisodeResult:
    import cv2

    cv2.setNumThreads(1)
    return forge_episode(*task)


# --------------------------------------------------------------------------- runs


@dataclass
class ForgeSummary:
    """The one summary a run prints at the end."""

    output: str
    episodes_total: int = 0
    episodes_resumed: int = 0
    episodes_written: int = 0
    episodes_without_samples: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    samples: int = 0
    samples_with_depth: int = 0
    windows: int = 0
    frames: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    instruction_sources: Counter[str] = field(default_factory=Counter)
    instruction_errors: list[str] = field(default_factory=list)
    stage_seconds: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0
    engine: str = "local"
    workers: int = 1
    damaged_shards: list[str] = field(default_factory=list)

    def add(self, result: EpisodeResult) -> None:
        self.frames += result.frames
        self.windows += result.windows
        self.stage_seconds.update(result.seconds)
        if result.error is not None:
            self.failed.append((result.episode_id, result.error))
            return
        self.rejected.update(result.rejected)
        self.instruction_sources.update(result.instruction_sources)
        self.instruction_errors.extend(result.instruction_errors)
        if result.rows:
            self.episodes_written += 1
            self.samples += len(result.rows)
            self.samples_with_depth += sum(bool(r["has_depth"]) for r in result.rows)
        else:
            self.episodes_without_samples += 1

    def lines(self) -> list[str]:
        share = self.samples_with_depth / self.samples if self.samples else 0.0
        rejected = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        out = [
            f"forged {self.output}: {self.episodes_written} episode(s) written, {self.samples} triplet(s) "
            f"({share:.0%} with depth), {self.episodes_without_samples} episode(s) without samples, "
            f"{self.episodes_resumed} already done, {len(self.failed)} failed; "
            f"{self.frames} frames, {self.windows} windows in {self.seconds:.1f} s "
            f"({self.engine}, {self.workers} worker(s))",
            f"rejected: {rejected}",
        ]
        if self.instruction_sources:
            out.append(
                "instructions: " + ", ".join(f"{k} {v}" for k, v in sorted(self.instruction_sources.items()))
            )
        for line in self.damaged_shards:
            out.append(f"damaged shard {line}")
        for episode, error in self.failed:
            out.append(f"failed {episode}: {error}")
        for error in self.instruction_errors[:5]:
            out.append(f"instruction fallback: {error}")
        return out


def _iter_results(
    config: ForgeConfig,
    todo: Sequence[EpisodeRef],
    cache_dir: str | None,
    workers: int,
    engine: str,
    ray_address: str | None,
    ray_stats: RayRunStats | None = None,
) -> Iterator[EpisodeResult]:
    tasks = [(config, ref, cache_dir) for ref in todo]
    if engine == "ray":
        yield from _iter_ray(tasks, workers, ray_address, ray_stats)
        return
    if engine != "local":
        raise ConfigError(f"engine {engine!r}: expected local or ray")
    if workers <= 1 or len(tasks) <= 1:
        forger = EpisodeForger(config, cache_dir)
        for _, ref, _ in tasks:
            yield forger.forge(ref)
        return
    import multiprocessing

    # forkserver: workers fork from a clean single-threaded server that imported the pipeline once, so
    # they start fast (no per-worker torch/OpenCV import) without forking a multi-threaded parent.
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload(["tracegen.forge.pipeline"])
    with context.Pool(processes=workers) as pool:
        yield from pool.imap_unordered(_forge_task, tasks, chunksize=1)


def _iter_ray(
    tasks: list[tuple[ForgeConfig, EpisodeRef, str | None]],
    workers: int,
    address: str | None,
    stats: RayRunStats | None = None,
) -> Iterator[EpisodeResult]:
    """Episodes as Ray tasks (:mod:`tracegen.forge.ray_engine`): bounded in flight, killed workers retried."""
    config = RayEngineConfig(address=address, workers=max(1, workers))
    ids = [ref.episode_id for _, ref, _ in tasks]

    def died(episode_id: str, message: str) -> EpisodeResult:
        return EpisodeResult(episode_id, error=message)

    yield from iter_ray_results(_forge_task_parts, tasks, config, ids, died, stats)


def _forge_task_parts(config: ForgeConfig, ref: EpisodeRef, cache_dir: str | None) -> EpisodeResult:
    return _forge_task((config, ref, cache_dir))


def run_forge(
    refs: Sequence[EpisodeRef],
    output: str | Path,
    config: ForgeConfig | None = None,
    workers: int = 1,
    engine: str = "local",
    ray_address: str | None = None,
    resume: bool = True,
    progress: bool = False,
    ray_stats: RayRunStats | None = None,
) -> ForgeSummary:
    """Forge ``refs`` into the dataset at ``output`` (created or resumed); returns the summary.
    ``ray_stats`` (engine ``ray``) is filled with what the scheduler saw (tasks in flight, deaths)."""
    config = config or ForgeConfig()
    output = Path(output)
    ids = Counter(r.episode_id for r in refs)
    dupes = sorted(k for k, v in ids.items() if v > 1)
    if dupes:
        raise InputError(f"duplicate episode id(s) {dupes[:3]}: give each source a distinct --source-name")
    sources = sorted(
        {(r.source, r.path if r.kind == "lerobot" else str(Path(r.path).parent), r.kind) for r in refs}
    )
    writer = DatasetWriter(
        output,
        config.trace,
        forge_config=config,
        sources=[{"name": n, "path": p, "kind": k} for n, p, k in sources],
        rows_per_shard=config.writer.rows_per_shard,
        compression=config.writer.compression,
        resume=resume,
    )
    done = writer.done_episodes
    todo = [r for r in refs if r.episode_id not in done]
    summary = ForgeSummary(
        str(output),
        episodes_total=len(refs),
        episodes_resumed=len(refs) - len(todo),
        engine=engine,
        workers=workers,
        damaged_shards=list(writer.damaged),
    )
    cache_dir = config.instructions.cache_dir or str(output / ".vlm_cache")
    start = time.perf_counter()
    results = _iter_results(config, todo, cache_dir, workers, engine, ray_address, ray_stats)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=len(todo), desc="forge", unit="episode")
    received = 0
    try:
        for result in results:
            received += 1
            summary.add(result)
            if result.error is not None:
                writer.add_failure(result.episode_id, result.error)
            else:
                writer.add(result.episode_id, result.rows, result.rejected)
    except BaseException:
        # Keep finished episodes for --resume (e.g. on Ctrl-C), but a run that failed before any
        # episode finished (missing backend, bad config) leaves no dataset behind.
        if received:
            writer.close()
        raise
    else:
        writer.close()
    finally:
        summary.seconds = time.perf_counter() - start
    return summary


def with_overrides(config: ForgeConfig, **sections: dict[str, Any]) -> ForgeConfig:
    """``config`` with some fields of named sections replaced (``tracking={"backend": "lk"}``)."""
    return replace(
        config, **{name: replace(getattr(config, name), **values) for name, values in sections.items()}
    )
