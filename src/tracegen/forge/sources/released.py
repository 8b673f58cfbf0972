"""The authors' released TraceForge/TraceGen layout (official-code.md §6.3, §5), read as-is.

Per episode: ``images/<stem>.png``, ``samples/<stem>.npz`` (``keypoints`` (400, 2), ``traj``
(400, T, 2|3) pixel u, v and depth z, padded with -inf, ``valid_steps`` (T,)), optional
``depth/<stem>_raw.npz`` (``depth`` metres) and ``three_instructions.json``. These episodes are
already traced, so TraceForge converts each sample straight into a triplet (no tracking): u, v are
divided by the image size, the first L+1 steps are kept, and padding repeats the last valid step.
They store no visibility, so every point counts as visible.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen.errors import InputError
from tracegen.forge.sources.common import natural_key, read_json, read_rgb
from tracegen.io import READ_ERRORS, open_npz
from tracegen.trace import Trace, TraceMeta, TraceSpec


def is_released_episode(folder: Path) -> bool:
    return (folder / "samples").is_dir() and (folder / "images").is_dir()


@dataclass
class ReleasedSample:
    """One already-traced sample: query image, optional depth, and its trace."""

    query_frame: int
    rgb: np.ndarray
    depth: np.ndarray | None
    trace: Trace


def read_instructions(folder: Path) -> list[str]:
    path = folder / "three_instructions.json"
    if not path.is_file():
        return []
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with instruction_1..3")
    return [
        str(data[k]).strip() for k in sorted(data) if k.startswith("instruction") and str(data[k]).strip()
    ]


def read_released_samples(
    folder: Path, spec: TraceSpec, source: str, episode_id: str
) -> list[ReleasedSample]:
    """All samples of one released episode folder as traces of ``spec.num_steps`` steps."""
    files = sorted((folder / "samples").glob("*.npz"), key=natural_key)
    if not files:
        raise InputError(f"{folder}: released episode has no samples/*.npz")
    out = []
    for path in files:
        try:
            with np.load(path, allow_pickle=False) as data:
                traj = np.asarray(data["traj"], dtype=np.float64)
                valid = np.asarray(data["valid_steps"], dtype=bool) if "valid_steps" in data.files else None
                frame = (
                    int(np.asarray(data["frame_index"]).ravel()[0])
                    if "frame_index" in data.files
                    else len(out)
                )
                image_rel = str(data["image_path"]) if "image_path" in data.files else ""
        except READ_ERRORS as err:
            raise InputError(f"{path}: cannot read released sample ({type(err).__name__}: {err})") from None
        image_path = folder / image_rel if image_rel else folder / "images" / (path.stem + ".png")
        if not image_path.is_file():
            image_path = folder / "images" / (path.stem + ".png")
        rgb = read_rgb(image_path)
        h, w = rgb.shape[:2]
        depth = None
        depth_path = folder / "depth" / f"{path.stem}_raw.npz"
        if depth_path.is_file():
            with open_npz(depth_path, "released depth") as data:
                depth = np.asarray(data["depth"], dtype=np.float32)
            if depth.shape != (h, w):
                raise InputError(f"{depth_path}: depth is {depth.shape[::-1]} but the image is {w}x{h}")
        if traj.ndim != 3 or traj.shape[-1] not in (2, 3):
            raise InputError(f"{path}: traj must be (N, T, 2|3), got {traj.shape}")
        finite = np.isfinite(traj).all(axis=(0, 2))
        valid = finite if valid is None else (valid[: traj.shape[1]] & finite)
        num_valid = int(np.argmin(valid)) if not valid.all() else len(valid)
        num_valid = max(1, min(num_valid, spec.num_steps))
        if not np.isfinite(traj[:, :num_valid]).all():
            raise InputError(f"{path}: traj has non-finite values inside its valid steps")
        uv = traj[:, :num_valid, :2]
        has_depth = traj.shape[-1] == 3 and bool((traj[:, :num_valid, 2] > 0).all())
        z = traj[:, :num_valid, 2] if has_depth else None
        pad = spec.num_steps - num_valid
        uv = np.concatenate([uv, np.repeat(uv[:, -1:], pad, axis=1)], axis=1)
        if z is not None:
            z = np.concatenate([z, np.repeat(z[:, -1:], pad, axis=1)], axis=1)
        meta = TraceMeta(
            image_size=(w, h),
            query_frame=frame,
            source=source,
            episode=episode_id,
            extra={"released_file": path.name},
        )
        trace = Trace.from_pixels(uv, z, meta, valid=np.arange(spec.num_steps) < num_valid)
        out.append(ReleasedSample(frame, rgb, depth if has_depth else None, trace))
    return out
