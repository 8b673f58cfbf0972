"""The authors' released TraceForge layout: the one reader that forging and training share.

A root is one episode folder or a folder of episode folders. An episode is a folder holding both
``images/`` and ``samples/``:

- ``samples/<stem>.npz``: ``traj`` (N, T, 2|3) float, pixel u, v (and depth z, metres) of the query
  camera, -inf after the valid steps; ``valid_steps`` (T,) bool; ``frame_index`` [q] (index into the
  episode's processed frames); ``image_path`` (relative to the episode); ``keypoints`` (N, 2).
- ``images/<stem>.png``: the RGB query frame (used when ``image_path`` is absent or names no file).
- ``depth/<stem>_raw.npz`` (``depth`` (H, W) float metres), else ``depth/<stem>.png`` (uint16, 0.1 mm).
- ``<episode name>.npz``: ``intrinsics`` (T, 3, 3) per processed frame, or one (3, 3), in pixels.
- ``three_instructions.json``: ``{"instruction_1": ..., "instruction_2": ..., "instruction_3": ...}``
  (a plain list of strings is accepted too).

Rules, the same for every caller: samples are listed in natural order; the valid steps are the leading
steps that ``valid_steps`` marks (all, if it is absent) *and* that are finite for every point, at most
S = L + 1; u, v are divided by the image size; everything after the valid steps repeats the last valid
step (so padded increments are zero); a trace has depth when it has a z channel that is > 0 at every
valid step (else z is 0); non-finite depth-map pixels become 0 (no measurement); K is the query frame's
intrinsics when the episode file holds them, else None. The layout stores no visibility.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.io import READ_ERRORS

DEPTH_PNG_UNIT_M = 1e-4
"""The authors' depth PNGs hold 0.1 mm per unit (uint16, saturating at 6.55 m)."""
INSTRUCTIONS_FILE = "three_instructions.json"


def natural_key(path: Path) -> list[Any]:
    """Sort key that orders ``frame2`` before ``frame10``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def is_episode(folder: Path) -> bool:
    """True if ``folder`` is one released episode (``images/`` and ``samples/``)."""
    return (folder / "samples").is_dir() and (folder / "images").is_dir()


def episodes(root: str | Path) -> list[Path]:
    """The episode folders of ``root`` (``root`` itself if it is one), sorted naturally."""
    root = Path(root)
    if is_episode(root):
        return [root]
    found = sorted((p for p in root.iterdir() if p.is_dir() and is_episode(p)), key=natural_key)
    if not found:
        raise InputError(f"{root}: no episode folders with images/ and samples/ (authors' layout)")
    return found


def sample_files(episode: Path) -> list[Path]:
    """The ``samples/*.npz`` files of one episode, in natural order."""
    return sorted((episode / "samples").glob("*.npz"), key=natural_key)


def read_instructions(episode: Path) -> list[str]:
    """The episode's instructions in key order (stripped, non-empty strings); [] if it has no file."""
    path = episode / INSTRUCTIONS_FILE
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: cannot read instructions ({type(err).__name__}: {err})") from None
    if isinstance(data, dict):
        items = [data[k] for k in sorted(data) if k.startswith("instruction")]
    elif isinstance(data, list):
        items = data
    else:
        raise InputError(f"{path}: expected a JSON object with instruction_1..3 or a list of strings")
    return [x.strip() for x in items if isinstance(x, str) and x.strip()]


@dataclass(frozen=True)
class SampleFile:
    """The arrays of one ``samples/<stem>.npz``.

    traj: (N, T, C) float64 pixels (u, v) and metres (z), C = 2 or 3. valid_steps: (T,) bool.
    frame: query frame index (-1 if not stored). image: the query image file it names.
    """

    path: Path
    traj: np.ndarray
    valid_steps: np.ndarray
    frame: int
    image: Path

    @property
    def episode(self) -> Path:
        return self.path.parent.parent


def read_sample_file(path: Path) -> SampleFile:
    """Read one sample file (no pixels); :class:`InputError` naming it if it is damaged."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "traj" not in data.files:
                raise InputError(f"{path}: sample file lacks 'traj'")
            traj = np.asarray(data["traj"], dtype=np.float64)
            valid = (
                np.asarray(data["valid_steps"], dtype=bool).reshape(-1)
                if "valid_steps" in data.files
                else np.ones(traj.shape[1] if traj.ndim == 3 else 0, bool)
            )
            frame = int(np.asarray(data["frame_index"]).reshape(-1)[0]) if "frame_index" in data.files else -1
            image_rel = str(data["image_path"]) if "image_path" in data.files else ""
    except READ_ERRORS as err:
        raise InputError(f"{path}: cannot read released sample ({type(err).__name__}: {err})") from None
    if traj.ndim != 3 or traj.shape[-1] not in (2, 3):
        raise InputError(f"{path}: traj must be (N, T, 2|3), got {traj.shape}")
    episode = path.parent.parent
    image = episode / image_rel if image_rel else episode / "images" / f"{path.stem}.png"
    if not image.is_file():
        image = episode / "images" / f"{path.stem}.png"
    return SampleFile(path, traj, valid, frame, image)


def to_uvz(
    traj: np.ndarray, valid_steps: np.ndarray, width: int, height: int, num_steps: int
) -> tuple[np.ndarray, int, bool]:
    """A stored ``traj`` as (uvz (N, S, 3) float32 image fractions and metres, num_valid, has_depth).

    See the module docstring for the rules; S = ``num_steps``. ``num_valid`` may be 0 (step 0 not finite).
    """
    s = num_steps
    traj = np.asarray(traj, dtype=np.float64)[:, :s]
    n, t, channels = traj.shape
    finite = np.isfinite(traj).all(axis=(0, 2))
    flags = np.zeros(s, bool)
    k = min(t, valid_steps.size)
    flags[:k] = valid_steps[:k] & finite[:k]
    num_valid = int(np.cumprod(flags).sum())
    uvz = np.zeros((n, s, 3), np.float64)
    uvz[:, :t, 0] = traj[..., 0] / width
    uvz[:, :t, 1] = traj[..., 1] / height
    if channels == 3:
        uvz[:, :t, 2] = traj[..., 2]
    uvz = np.where(np.isfinite(uvz), uvz, 0.0).astype(np.float32)
    if 0 < num_valid < s:
        uvz[:, num_valid:] = uvz[:, num_valid - 1 : num_valid]
    has_depth = channels == 3 and num_valid > 0 and bool((uvz[:, :num_valid, 2] > 0).all())
    if not has_depth:
        uvz[..., 2] = 0.0
    return uvz, num_valid, has_depth


def image_size(path: Path) -> tuple[int, int]:
    """(W, H) of an image file without decoding its pixels."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return img.size
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise InputError(f"{path}: cannot read image ({type(err).__name__}: {err})") from None


def read_image(path: Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3)."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise InputError(f"{path}: cannot decode image ({type(err).__name__}: {err})") from None


def read_depth(episode: Path, stem: str, size: tuple[int, int]) -> np.ndarray | None:
    """The depth map (H, W) float32 metres of sample ``stem`` (0 = no measurement), or None.

    ``depth/<stem>_raw.npz`` wins over ``depth/<stem>.png``; ``size`` is the image's (W, H).
    """
    raw_npz = episode / "depth" / f"{stem}_raw.npz"
    png = episode / "depth" / f"{stem}.png"
    if raw_npz.is_file():
        try:
            with np.load(raw_npz, allow_pickle=False) as data:
                depth = np.asarray(data["depth"], dtype=np.float32)
        except READ_ERRORS as err:
            raise InputError(f"{raw_npz}: cannot read depth ({type(err).__name__}: {err})") from None
        where = raw_npz
    elif png.is_file():
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(png) as img:
                stored = np.asarray(img)
        except (UnidentifiedImageError, OSError, ValueError) as err:
            raise InputError(f"{png}: cannot read depth ({type(err).__name__}: {err})") from None
        if stored.ndim != 2 or stored.dtype.kind not in "ui":
            raise InputError(f"{png}: depth must be a single-channel 16-bit PNG, got {stored.dtype}")
        depth = stored.astype(np.float32) * np.float32(DEPTH_PNG_UNIT_M)
        where = png
    else:
        return None
    w, h = size
    if depth.shape != (h, w):
        raise InputError(f"{where}: depth is {depth.shape[::-1]} but the image is {w}x{h}")
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def read_intrinsics(episode: Path, frame: int) -> np.ndarray | None:
    """K (3, 3) float64 of processed frame ``frame`` from ``<episode>/<episode name>.npz``, or None."""
    path = episode / f"{episode.name}.npz"
    if frame < 0 or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if "intrinsics" not in data.files:
                return None
            intr = np.asarray(data["intrinsics"], dtype=np.float64)
    except READ_ERRORS as err:
        raise InputError(f"{path}: cannot read intrinsics ({type(err).__name__}: {err})") from None
    if intr.shape == (3, 3):
        return intr
    if intr.ndim == 3 and intr.shape[1:] == (3, 3) and frame < intr.shape[0]:
        return intr[frame]
    return None


@dataclass
class ReleasedSample:
    """One released sample, read in full.

    image: (H, W, 3) uint8. depth: (H, W) float32 metres or None. K: (3, 3) pixels or None.
    uvz: (N, S, 3) float32 (u/W, v/H, z metres), padded after ``num_valid``.
    """

    file: SampleFile
    image: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray | None
    uvz: np.ndarray
    num_valid: int
    has_depth: bool

    @property
    def frame(self) -> int:
        return self.file.frame


def read_sample(path: Path, num_steps: int) -> ReleasedSample:
    """Everything of one sample file: image, depth, K and its trace over ``num_steps`` steps."""
    file = read_sample_file(path)
    image = read_image(file.image)
    h, w = image.shape[:2]
    uvz, num_valid, has_depth = to_uvz(file.traj, file.valid_steps, w, h, num_steps)
    depth = read_depth(file.episode, path.stem, (w, h))
    K = read_intrinsics(file.episode, file.frame)
    return ReleasedSample(file, image, depth, K, uvz, num_valid, has_depth)
