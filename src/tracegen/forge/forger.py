"""One episode through every TraceForge stage: frames -> chunks -> windows -> tracks -> 3D lift ->
retargeted traces -> rows (:class:`EpisodeForger`).

Frames are streamed once for motion chunking (when the source has no event labels) and once for
tracking; a bounded buffer of ``tracking.window_frames`` frames feeds one window per query frame, so
memory does not grow with video length. Every window either becomes one observation-trace-language
row or a counted rejection reason. Any :class:`~tracegen.errors.TracegenError` while reading an
episode fails that episode only (``EpisodeResult.error``).
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from tracegen import geometry
from tracegen.errors import BackendUnavailableError, ConfigError, InputError, TracegenError
from tracegen.forge.chunking import Chunk, analysis_gray, chunks_from_events, chunks_from_motion, frame_motion
from tracegen.forge.config import ForgeConfig
from tracegen.forge.depth_pose import resolve_backend
from tracegen.forge.depth_pose.camera_motion import background_mask, is_still
from tracegen.forge.depth_pose.odometry import estimate_poses
from tracegen.forge.end_effector import end_effector_track
from tracegen.forge.episode import Episode, EpisodeRef, Frame
from tracegen.forge.homography import camera_homographies
from tracegen.forge.instructions import InstructionGenerator
from tracegen.forge.lift import lift_2d, lift_with_depth
from tracegen.forge.sources import open_episode
from tracegen.forge.static_hold import hold_static_points
from tracegen.forge.summary import EpisodeResult
from tracegen.forge.timing import StageTimer
from tracegen.forge.tracking import make_tracker
from tracegen.forge.writer import make_row
from tracegen.trace import Trace, TraceMeta, query_grid, sample_depth_at

WHOLE_EPISODE = 1 << 62
"""The end frame of the one chunk an episode forms when chunking is off."""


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
            yield Frame(frame.index, rgb, depth, K, frame.T_world_cam, frame.ee_world)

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

    @staticmethod
    def _grays(rgb: np.ndarray) -> np.ndarray:
        """Grey frames (T, H, W) uint8 of RGB frames (T, H, W, 3), as the LK tracker sees them."""
        import cv2

        return np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb])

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
                homographies, failed = camera_homographies(track, (w, h), cfg.depth_pose)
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
            pose_ok = None  # frames whose camera pose is known (None: all)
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
                pose_ok = ~odo.failed
                meta.extra["pose_source"] = backend
                meta.extra["pose_inliers_median"] = (
                    int(np.median(odo.inliers[1:])) if len(odo.inliers) > 1 else 0
                )
            meta.T_world_cam = poses
            static = None
            if cfg.depth_pose.static_hold.enabled:
                held = hold_static_points(
                    self._grays(rgb), grid_track, depths, K, poses, cfg.depth_pose.static_hold, pose_ok
                )
                grid_track, static = held.track, held.static
                meta.extra["static_hold"] = held.counts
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
                static=static,
            )
            query_depth = depths[0]
        half = max(1, trace.num_steps // 2)
        if (trace.visible[:, :half].all(axis=1)).mean() < cfg.lift.min_visible_fraction:
            timer.add("lift_retarget", start)
            return None, "too_few_visible_points", None
        trace = trace.retargeted(spec)
        if meta.extra.get("pose_source") == "sensor" and all(f.ee_world is not None for f in frames):
            ee = end_effector_track(
                np.stack([f.ee_world for f in frames]),
                trace.meta.T_world_cam[0],
                K0,
                (w, h),
                np.asarray(trace.meta.retarget["source_time"]),
            )
            if ee is not None:
                trace.meta.extra["ee_uvz"] = ee.tolist()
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
                said = episode.instructions_for(chunk.start, chunk.end)  # a subtask's own, if it has one
                made = self.instructions.generate(thumbs, said, labels, episode.embodiment)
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


def forge_task(task: tuple[ForgeConfig, EpisodeRef, str | None]) -> EpisodeResult:
    import cv2

    cv2.setNumThreads(1)
    return forge_episode(*task)
