"""TraceForge on real video without labels: still-background drift, the DROID EE projection residual,
the share of a clip's motion that ends up in triplets, and overlay grids.

Every clip in the real-data folder (default: the shared data folder, ``../shared/data/real`` next to
the repository) is forged with the default config at ``--side`` (256) pixels, twice in the same run:
"new" (the default) and "before" (``tracking.occlusion.enabled=false``,
``depth_pose.camera_motion.detect_still=false``, ``depth_pose.camera_motion.background_only=false``).

- **still drift** (static-camera clips): per triplet, each grid point's largest displacement from its
  query pixel over the valid steps (pixels at 256 px); the triplet's value is the median over the grid
  (at least half the grid is background in these clips) and its 70th percentile; the table gives the
  median over the clip's triplets;
- **EE projection residual** (clips with ``trajectory.json``, i.e. the DROID episode's fixed exterior
  camera): for each triplet, the recorded end-effector path (x, y, z, roll, pitch, yaw in the robot
  base) at the triplet's retargeted source times is projected by the best pinhole camera (pose,
  focal length; principal point at the image centre) with the best fixed offset in the end-effector
  frame, onto the visible steps of each moving grid point; the point with the lowest RMS residual is
  the gripper. Then one camera is fitted to all triplets' gripper points together (the camera is
  fixed), and the median over triplets of that joint fit's RMS residual (pixels at 256 px) is reported;
- **motion share**: the per-frame motion of chunking's probe grid (after a homography), summed over the
  frames that written triplets cover up to their last valid step, divided by its sum over the clip;
- overlays of up to ``--per-clip`` triplets per clip (most motion first) as one grid image per variant.

    nice -n 19 .venv/bin/python benchmarks/forge_real.py --out /tmp/forge_real
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

BEFORE = (
    "tracking.occlusion.enabled=false",
    "depth_pose.camera_motion.detect_still=false",
    "depth_pose.camera_motion.background_only=false",
)
STATIC_CAMERA = ("human_coffee_pour", "franka_lift", "exterior1", "franka_drawer_rgbd")
"""Clips of the shared folder filmed by a still camera (its MANIFEST.md)."""
REFERENCE_SIDE = 256
MIN_MOVING_PX = 5.0
"""Grid points moving less than this (pixels at 256 px) are not gripper candidates."""
MIN_FIT_STEPS = 6
ASSUMED_FOV_DEG = 60.0
TILE = 256


def still_drift(trace) -> tuple[float, float]:
    """(median, 70th percentile) over the grid of each point's largest displacement, pixels at 256 px."""
    scale = REFERENCE_SIDE / max(trace.meta.image_size)
    uv = trace.to_pixels()[:, trace.valid] * scale
    largest = np.linalg.norm(uv - uv[:, :1], axis=-1).max(axis=1)
    return float(np.median(largest)), float(np.percentile(largest, 70))


def ee_path(trajectory: list[dict], frames: list[int], source_time: np.ndarray):
    """End-effector positions (S, 3) and rotations (S, 3, 3) in the robot base at fractional steps."""
    from scipy.spatial.transform import Rotation, Slerp

    idx = np.clip(np.asarray(frames), 0, len(trajectory) - 1)
    pos = np.array([[trajectory[i][k] for k in ("x", "y", "z")] for i in idx], np.float64)
    rot = Rotation.from_euler("xyz", [[trajectory[i][k] for k in ("roll", "pitch", "yaw")] for i in idx])
    t = np.clip(source_time, 0, len(idx) - 1)
    i0 = np.minimum(np.floor(t).astype(int), len(idx) - 1)
    i1 = np.minimum(i0 + 1, len(idx) - 1)
    a = (t - i0)[:, None]
    p = pos[i0] * (1 - a) + pos[i1] * a
    slerp = Slerp(np.arange(len(idx)), rot) if len(idx) > 1 else None
    R = (slerp(t) if slerp is not None else rot[np.zeros(len(t), int)]).as_matrix()
    return p, R


def project(params: np.ndarray, p: np.ndarray, R: np.ndarray, offset: np.ndarray, centre: np.ndarray):
    """Pixels (S, 2) of EE points p + R offset for camera params (rvec 3, tvec 3, log focal 1)."""
    from scipy.spatial.transform import Rotation

    X = p + np.einsum("sij,j->si", R, offset)
    cam = X @ Rotation.from_rotvec(params[:3]).as_matrix().T + params[3:6]
    z = np.where(np.abs(cam[:, 2]) < 1e-6, 1e-6, cam[:, 2])
    return np.exp(params[6]) * cam[:, :2] / z[:, None] + centre


def fit_camera(paths: list[tuple], pix: list[np.ndarray], centre: np.ndarray, focal0: float):
    """Least-squares camera (shared) + per-path EE offsets; returns (params, offsets, RMS per path)."""
    import cv2
    from scipy.optimize import least_squares

    p_all = np.concatenate([p for p, _ in paths])
    uv_all = np.concatenate(pix)
    K = np.array([[focal0, 0, centre[0]], [0, focal0, centre[1]], [0, 0, 1]])
    _, rvec, tvec = cv2.solvePnP(p_all, uv_all, K, None, flags=cv2.SOLVEPNP_SQPNP)
    x0 = np.concatenate([rvec.ravel(), tvec.ravel(), [np.log(focal0)], np.zeros(3 * len(paths))])

    def residual(x):
        out = []
        for k, ((p, R), uv) in enumerate(zip(paths, pix, strict=True)):
            out.append((project(x[:7], p, R, x[7 + 3 * k : 10 + 3 * k], centre) - uv).ravel())
        return np.concatenate(out)

    sol = least_squares(residual, x0, loss="soft_l1", f_scale=2.0, max_nfev=200)
    res = residual(sol.x)
    rms, start = [], 0
    for uv in pix:
        r = res[start : start + uv.size].reshape(-1, 2)
        rms.append(float(np.sqrt((r**2).sum(axis=1).mean())))
        start += uv.size
    return sol.x, rms


def ee_residual(samples, trajectory: list[dict]) -> dict:
    """The DROID check (see the module docstring); pixels at 256 px."""
    picks, paths, pix = [], [], []
    for sample in samples:
        trace = sample.trace
        scale = REFERENCE_SIDE / max(trace.meta.image_size)
        w, h = trace.meta.image_size
        centre = np.array([(w - 1) / 2, (h - 1) / 2]) * scale
        focal0 = 0.5 * h * scale / np.tan(np.deg2rad(ASSUMED_FOV_DEG) / 2)
        uv = trace.to_pixels() * scale
        valid = trace.valid
        st = np.asarray(trace.meta.retarget["source_time"])
        p, R = ee_path(trajectory, trace.meta.extra["frames"], st)
        motion = np.linalg.norm(uv[:, valid] - uv[:, :1], axis=-1).max(axis=1)
        best = None
        for n in np.nonzero(motion >= MIN_MOVING_PX)[0]:
            steps = valid & trace.visible[n]
            if steps.sum() < MIN_FIT_STEPS:
                continue
            try:
                _, rms = fit_camera([(p[steps], R[steps])], [uv[n, steps]], centre, focal0)
            except Exception:  # cv2 / scipy on degenerate paths
                continue
            if best is None or rms[0] < best[0]:
                best = (rms[0], n, steps)
        if best is None:
            continue
        picks.append(best[0])
        paths.append((p[best[2]], R[best[2]]))
        pix.append(uv[best[1], best[2]])
    if not picks:
        return {"triplets": 0}
    _, joint = fit_camera(paths, pix, centre, focal0)
    return {
        "triplets": len(picks),
        "per_triplet_best_px": float(np.median(picks)),
        "joint_px": float(np.median(joint)),
    }


def frame_motions(forger, episode) -> dict[int, float]:
    """Chunking's per-frame motion (fraction of the diagonal) of every sampled frame."""
    from tracegen.forge.chunking import analysis_gray, frame_motion
    from tracegen.forge.timing import StageTimer

    cfg = forger.config.chunking
    out, prev = {}, None
    for frame in forger._frames(episode, StageTimer()):
        gray = analysis_gray(frame.rgb, cfg.analysis_side)
        out[frame.index] = 0.0 if prev is None else frame_motion(prev, gray, cfg)
        prev = gray
    return out


def covered_frames(trace) -> set[int]:
    frames = trace.meta.extra["frames"]
    last = float(np.asarray(trace.meta.retarget["source_time"])[trace.valid][-1])
    return set(frames[: int(np.ceil(last)) + 1])


def tile(image: np.ndarray) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    s = TILE / max(h, w)
    small = cv2.resize(image, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    out = np.zeros((TILE, TILE, 3), np.uint8)
    out[: small.shape[0], : small.shape[1]] = small
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_data = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
    parser.add_argument(
        "--data", default=str(default_data), help="the real-clip folder (the shared data folder)"
    )
    parser.add_argument("--out", default="/tmp/forge_real", help="overlay grids and the JSON table go here")
    parser.add_argument("--side", type=int, default=REFERENCE_SIDE, help="sampling.max_side of the check")
    parser.add_argument("--per-clip", type=int, default=3, help="overlays per clip in the grid")
    parser.add_argument("--no-before", action="store_true", help="skip the 'before' rows")
    parser.add_argument("--set", action="append", default=[], help="extra config overrides (both rows)")
    parser.add_argument("--clips", default="", help="only clips whose path has one of these")
    parser.add_argument("--no-ee", action="store_true", help="skip the EE projection fit (slow)")
    args = parser.parse_args()

    import cv2

    cv2.setNumThreads(1)
    from tracegen.forge.config import resolve_config
    from tracegen.forge.forger import EpisodeForger
    from tracegen.forge.sources import discover, open_episode
    from tracegen.forge.writer import row_to_sample
    from tracegen.viz.overlay import render_overlay, save_png

    data = Path(args.data)
    if not data.is_dir():
        raise SystemExit(f"{data}: no real-clip folder (pass --data)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    refs = discover(data)
    if args.clips:
        refs = [r for r in refs if any(key in r.path for key in args.clips.split(","))]
    print(
        f"{len(refs)} clips in {data.name}/, forged at {args.side} px; drift and residuals in px at 256 px\n"
    )
    print(
        "| clip | camera | tracker | triplets | mean valid steps | camera_motion | still drift median / p70 "
        "(px) | EE residual joint / per-triplet (px) | motion share | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    table, grids = [], {}
    variants = [("new", ())] + ([] if args.no_before else [("before", BEFORE)])
    motions: dict[str, dict[int, float]] = {}
    for ref in refs:
        static = any(key in ref.path for key in STATIC_CAMERA)
        for label, extra in variants:
            config = resolve_config("default", [f"sampling.max_side={args.side}", *args.set, *extra])
            forger = EpisodeForger(config)
            start = time.perf_counter()
            result = forger.forge(ref)
            seconds = time.perf_counter() - start
            samples = [row_to_sample(r) for r in result.rows]
            row = {"clip": ref.episode_id, "static": static, "tracker": label, "triplets": len(samples)}
            row["error"] = result.error
            row["rejected"] = result.rejected
            if samples:
                row["steps"] = float(np.mean([s.trace.num_valid for s in samples]))
                kinds: dict[str, int] = {}
                for s in samples:
                    kind = s.trace.meta.extra.get("camera_motion", "?")
                    kinds[kind] = kinds.get(kind, 0) + 1
                row["camera_motion"] = kinds
                if static:
                    drift = np.array([still_drift(s.trace) for s in samples])
                    row["drift_median_px"], row["drift_p70_px"] = np.median(drift, axis=0).tolist()
                trajectory = Path(ref.path).parent / "trajectory.json"
                if static and trajectory.is_file() and not args.no_ee:
                    row["ee"] = ee_residual(samples, json.loads(trajectory.read_text()))
                if ref.episode_id not in motions:
                    motions[ref.episode_id] = frame_motions(forger, open_episode(ref))
                covered = set().union(*(covered_frames(s.trace) for s in samples))
                m = motions[ref.episode_id]
                total = sum(m.values())
                row["motion_share"] = sum(v for k, v in m.items() if k in covered) / total if total else 0.0
                picks = sorted(
                    samples, key=lambda s: -np.abs(s.trace.increments()[..., :2]).sum(axis=1).max()
                )[: args.per_clip]
                tiles = [tile(render_overlay(s.rgb, s.trace, title=f"{s.sample_id} {label}")) for s in picks]
                grids.setdefault(label, []).append(tiles)
            table.append(row)
            drift = (
                f"{row['drift_median_px']:.2f} / {row['drift_p70_px']:.2f}"
                if "drift_median_px" in row
                else "-"
            )
            ee = row.get("ee", {})
            ee_cell = f"{ee['joint_px']:.1f} / {ee['per_triplet_best_px']:.1f}" if ee.get("triplets") else "-"
            kinds = ", ".join(f"{k} {v}" for k, v in row.get("camera_motion", {}).items()) or "-"
            share = f"{row['motion_share']:.0%}" if "motion_share" in row else "-"
            print(
                f"| {ref.episode_id} | {'static' if static else 'moving'} | {label} | {len(samples)} | "
                f"{row.get('steps', 0):.1f} | {kinds} | {drift} | {ee_cell} | {share} | {seconds:.0f} |",
                flush=True,
            )
    for label, rows in grids.items():
        width = max(len(r) for r in rows)
        blank = np.zeros((TILE, TILE, 3), np.uint8)
        image = np.concatenate([np.concatenate(r + [blank] * (width - len(r)), axis=1) for r in rows], axis=0)
        path = save_png(out / f"overlays_{label}.png", image)
        print(f"\noverlay grid ({label}): {path}")
    (out / "forge_real.json").write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
