"""TraceForge (paper §3): any manipulation video -> observation-trace-language triplets.

Stages (one module each): ``sources`` (videos, image folders, RGB-D/sim episodes, LeRobot, the
authors' released layout -> :class:`Episode`), ``chunking`` (event labels or motion), ``tracking``
(OpenCV LK with forward-backward visibility; optional CoTracker3), ``depth_pose`` (sensor,
rgbd-odometry, learned monocular depth), ``lift`` (3D lift, world -> query camera, then
``Trace.retargeted``), ``homography`` (2D camera motion without depth), ``instructions``
(OpenAI-compatible VLM client or offline labels), ``writer`` (Parquet shards + ``dataset.json``),
``forger`` (every stage for one episode), ``pipeline`` (a run: local, multi-process or Ray), with
``timing`` (seconds per stage) and ``summary`` (per-episode results, the run's summary).
"""

from __future__ import annotations

from tracegen.forge.config import ForgeConfig, resolve_config
from tracegen.forge.episode import Episode, EpisodeRef, Event, Frame

__all__ = ["Episode", "EpisodeRef", "Event", "ForgeConfig", "Frame", "resolve_config"]
