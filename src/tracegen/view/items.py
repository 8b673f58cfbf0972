"""What the viewer shows, read from a forged dataset, an RGB-D/sim episode, a prediction or a trace file.

Every source becomes a list of :class:`ViewItem` (one per sample the user scrubs through), all in the
query camera's frame (OpenCV: x right, y down, z forward, metres), so the drawing code has one case.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.io import open_npz, read_json
from tracegen.trace import Trace
from tracegen.view.config import ViewConfig


@dataclass(frozen=True)
class ViewItem:
    """One sample of the viewer.

    label: its name on the timeline.  rgb: (H, W, 3) uint8 query image.  depth: (H, W) float32 metres
    (0 = none) or None.  K: (3, 3) pixels or None.  traces: the trace first, then other samples of a
    prediction.  instructions: language.  T_query_cam: (T, 4, 4) later cameras mapped into the query
    camera (identity first) or None.  robot_path: (T, 3) hand positions in the query camera, metres.
    robot_links: (B, 3) robot body positions at the query frame (a chain), metres.  info: free text.
    """

    label: str
    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray | None
    traces: tuple[Trace, ...] = ()
    instructions: tuple[str, ...] = ()
    T_query_cam: np.ndarray | None = None
    robot_path: np.ndarray | None = None
    robot_links: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


def relative_poses(T_world_cam: np.ndarray | None) -> np.ndarray | None:
    """(T, 4, 4) ``T_world_cam`` of a window -> ``T_query_cam`` (each camera in the first camera's frame)."""
    if T_world_cam is None or len(T_world_cam) == 0:
        return None
    poses = np.asarray(T_world_cam, np.float64)
    return np.einsum("ij,tjk->tik", geometry.invert_transform(poses[0]), poses)


# --------------------------------------------------------------------------- forged datasets


def forged_items(root: str | Path, config: ViewConfig) -> list[ViewItem]:
    """Samples of a forged dataset (docs/data-format.md §3), at most ``config.max_samples``."""
    from tracegen.forge.writer import iter_samples

    items = []
    for sample in iter_samples(root):
        if len(items) >= config.max_samples:
            break
        meta = sample.trace.meta
        items.append(
            ViewItem(
                label=sample.sample_id,
                rgb=sample.rgb,
                depth=sample.depth,
                K=meta.K,
                traces=(sample.trace,),
                instructions=tuple(sample.instructions),
                T_query_cam=relative_poses(meta.T_world_cam),
                info={
                    "source": meta.source,
                    "embodiment": meta.embodiment,
                    "query frame": meta.query_frame,
                    "valid steps": sample.trace.num_valid,
                    "depth": "yes" if sample.trace.has_depth else "no (2D trace)",
                    "pose source": meta.extra.get("pose_source", ""),
                },
            )
        )
    return items


# --------------------------------------------------------------------------- RGB-D / sim episodes


def _robot_geometry(root: Path, T_query_world: np.ndarray, frames: np.ndarray):
    """Robot hand path (T, 3) and body chain (B, 3) at ``frames[0]``, in the query camera; or (None, None)."""
    state_path, scene_path = root / "sim" / "state.npz", root / "sim" / "scene.json"
    if not (state_path.is_file() and scene_path.is_file()):
        return None, None
    scene = read_json(scene_path, "scene")
    if not isinstance(scene, dict):
        raise InputError(f"{scene_path}: scene must be a JSON object")
    names = list(scene.get("body_names", []))
    robot = scene.get("robot", {})
    if robot.get("base_body") not in names or robot.get("hand_body") not in names:
        return None, None
    base, hand = names.index(robot["base_body"]), names.index(robot["hand_body"])
    with open_npz(state_path, "simulator state") as state:
        xpos = np.asarray(state["body_xpos"], np.float64)  # (T, B, 3) world
    path = geometry.transform_points(T_query_world, xpos[frames, hand])
    links = geometry.transform_points(T_query_world, xpos[frames[0], base : hand + 1])
    return path, links


def episode_items(root: str | Path, config: ViewConfig) -> list[ViewItem]:
    """Query frames (every ``config.episode_query_stride``) of a ``tracegen.rgbd`` or simulated episode.

    A simulated episode (with ``sim/``) also gets its exact ground-truth trace per query frame and the
    robot (hand path over the window, arm bodies at the query frame).
    """
    from tracegen.sim.episode import read_episode

    root = Path(root)
    ep = read_episode(root)
    n = len(ep.rgb)
    is_sim = (root / "sim" / "state.npz").is_file()
    horizon_frames = max(int(ep.meta.get("fps", 10) * 4), 1)  # a 4-second window, like forged windows
    items = []
    for q in range(0, n, max(config.episode_query_stride, 1)):
        if len(items) >= config.max_samples:
            break
        frames = np.arange(q, min(q + horizon_frames, n))
        K = None if ep.K is None else np.asarray(ep.K[q], np.float64)
        T_world_cam = None if ep.T_world_cam is None else np.asarray(ep.T_world_cam, np.float64)
        traces: tuple[Trace, ...] = ()
        path = links = None
        if is_sim:
            from tracegen.sim.ground_truth import episode_ground_truth

            traces = (episode_ground_truth(root, q),)
            if T_world_cam is not None:
                path, links = _robot_geometry(root, geometry.invert_transform(T_world_cam[q]), frames)
        items.append(
            ViewItem(
                label=f"{root.name}/{q:06d}",
                rgb=ep.rgb[q],
                depth=None if ep.depth is None else ep.depth[q],
                K=K,
                traces=traces,
                instructions=tuple(str(s) for s in ep.meta.get("instructions", [])),
                T_query_cam=None if T_world_cam is None else relative_poses(T_world_cam[frames]),
                robot_path=path,
                robot_links=links,
                info={
                    "task": ep.meta.get("task", ""),
                    "embodiment": ep.meta.get("embodiment", ""),
                    "camera": ep.meta.get("camera", ""),
                    "query frame": q,
                    "trace": "simulator ground truth" if traces else "none (not simulated)",
                },
            )
        )
    return items


# --------------------------------------------------------------------------- predictions and trace files


def _blank_image(trace: Trace) -> np.ndarray:
    w, h = trace.meta.image_size
    return np.zeros((h, w, 3), np.uint8)


def prediction_items(
    path: str | Path,
    config: ViewConfig,
    rgb: str | Path | None = None,
    depth: str | Path | None = None,
    depth_unit: str | None = None,
    intrinsics: str | Path | None = None,
) -> list[ViewItem]:
    """A ``tracegen predict`` folder (trace.npz, samples/, summary.json) or one trace ``.npz``.

    The prediction folder does not keep the input: pass ``rgb`` (and ``depth``, ``depth_unit``,
    ``intrinsics``) to see the image and point cloud; otherwise the traces are drawn alone.
    """
    path = Path(path)
    folder = path if path.is_dir() else None
    main = Trace.load(folder / "trace.npz" if folder else path)
    traces = [main]
    instruction = ""
    if folder is not None:
        samples = sorted((folder / "samples").glob("sample_*.npz"))
        traces += [Trace.load(p) for p in samples[: config.samples_shown]]
        summary = folder / "summary.json"
        if summary.is_file():
            instruction = str(json.loads(summary.read_text()).get("instruction", ""))
    image, depth_m, K = _blank_image(main), None, main.meta.K
    if rgb is not None:
        from tracegen.control.predict import load_observation

        obs = load_observation(str(rgb), instruction or "-", depth, depth_unit, intrinsics)
        image, depth_m = obs.rgb, obs.depth
        K = obs.K if obs.K is not None else K
        w, h = main.meta.image_size
        if image.shape[:2] != (h, w):
            raise InputError(f"{rgb}: image is {image.shape[1]}x{image.shape[0]}, the trace's is {w}x{h}")
    return [
        ViewItem(
            label=path.name,
            rgb=image,
            depth=depth_m,
            K=K,
            traces=tuple(traces),
            instructions=(instruction,) if instruction else (),
            info={"samples": len(traces), "valid steps": main.num_valid},
        )
    ]


def load_items(
    source: str | Path,
    config: ViewConfig | None = None,
    rgb: str | Path | None = None,
    depth: str | Path | None = None,
    depth_unit: str | None = None,
    intrinsics: str | Path | None = None,
) -> list[ViewItem]:
    """Whatever ``source`` is (forged dataset, RGB-D/sim episode, prediction folder, trace .npz) as items."""
    from tracegen.dataset_format import CARD_NAME

    config = config or ViewConfig()
    path = Path(source)
    if not path.exists():
        raise InputError(f"{source}: no such file or folder")
    if path.is_file() and path.suffix == ".npz":
        items = prediction_items(path, config, rgb, depth, depth_unit, intrinsics)
    elif (path / CARD_NAME).is_file():
        items = forged_items(path, config)
    elif (path / "trace.npz").is_file():
        items = prediction_items(path, config, rgb, depth, depth_unit, intrinsics)
    elif (path / "meta.json").is_file() and (path / "rgb").is_dir():
        items = episode_items(path, config)
    else:
        raise InputError(
            f"{source}: not a forged dataset (dataset.json), an RGB-D/sim episode (meta.json + rgb/), "
            "a prediction folder (trace.npz) or a trace .npz"
        )
    if not items:
        raise InputError(f"{source}: nothing to show (no samples)")
    return items
