"""TraceForge accuracy against the simulator's exact ground truth (fixed and hand-held cameras).

For every simulated FR3 episode (``tracegen sim generate``; made here if ``--generate``), every
depth/pose backend (``sensor``: the simulator's depth and camera poses; ``rgbd-odometry``: its depth
only, poses estimated) and with / without camera-motion compensation, TraceForge traces are compared
with ``tracegen.sim.ground_truth`` tracks of the same query pixels, interpolated at the traces'
retargeted source times:

(a) the paper's appendix check: the grid point whose query-frame projection is nearest the end
    effector (FR3 TCP by forward kinematics), among the grid points that lie on the gripper (the
    nearest one overall is often the table seen between the fingers); its endpoint error per axis
    (x, y, z of the query camera, cm)
    against the end-effector trajectory (paper: mean 1.66 / 1.79 / 2.26, std 0.82 / 1.82 / 2.69 cm), and
    against the ground-truth track of that same grid point;
(b) all points visible in both: mean 3D error (cm) and 2D error (pixels), plus 2D end-point error;
    and the same on the moving points alone (ground truth moving > ``MOVING_PX`` in the window);
(c) visibility: the share of (point, step) pairs visible in the ground truth that the trace marks
    visible, and the share of points unoccluded through the whole window still visible at its end;
(d) the tail: the 99th percentile of the 3D error, the share of the summed error carried by errors
    above ``--tail-cm``, and which bodies those points lie on.

Each variant runs "new" (the default config) and "before" (``tracking.occlusion.enabled=false``,
``depth_pose.camera_motion.detect_still=false``, ``depth_pose.camera_motion.background_only=false``) in
the same run; ``demo`` is the path that makes the model's training data (128-pixel frames, one query
frame per episode).

    MUJOCO_GL=egl nice -n 19 .venv/bin/python benchmarks/forge_accuracy.py --generate 6 --root /tmp/simeps
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def interpolate(values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """values (N, T, D) at fractional steps (S,) -> (N, S, D)."""
    i0 = np.clip(np.floor(times).astype(int), 0, values.shape[1] - 1)
    i1 = np.minimum(i0 + 1, values.shape[1] - 1)
    a = (times - i0)[None, :, None]
    return values[:, i0] * (1 - a) + values[:, i1] * a


BEFORE = (
    "tracking.occlusion.enabled=false",
    "depth_pose.camera_motion.detect_still=false",
    "depth_pose.camera_motion.background_only=false",
)
DEMO = ("sampling.max_side=128", "tracking.max_queries_per_chunk=1")
MOVING_PX = 2.0
"""Points whose ground-truth track moves more than this (pixels of the 256-pixel renders) in a window
are "moving" (the arm, the block): their errors are reported apart, so holding still points cannot
hide a frozen arm."""


def body_class(name: str) -> str:
    """Coarse class of a simulator body name (where the error tail lies)."""
    if name.startswith("fr3/hand") or name.startswith("fr3/finger"):
        return "gripper"
    if name.startswith("fr3"):
        return "arm"
    return name.split("/")[0] or "none"


def episode_errors(
    ep_dir: Path,
    backend: str,
    compensate: bool,
    window: int,
    stride: int,
    jump_check: bool | None = None,
    overrides: tuple[str, ...] = (),
    first_only: bool = False,
) -> dict:
    from tracegen import geometry
    from tracegen.forge.config import resolve_config, with_overrides
    from tracegen.forge.forger import EpisodeForger
    from tracegen.forge.sources import discover, open_episode
    from tracegen.forge.timing import StageTimer
    from tracegen.robots.fr3 import fr3_tcp_pose
    from tracegen.sim.ground_truth import SimGroundTruth

    lift = {"compensate_camera": compensate, "min_valid_steps": 1}
    if jump_check is not None:
        lift["depth_jump_check"] = jump_check
    config = with_overrides(
        resolve_config("default", ["sampling.max_side=1024", *overrides]),
        depth_pose={"backend": backend},
        lift=lift,
        chunking={"use_events": False, "by_motion": False},
        sampling={"target_fps": None},
    )
    forger = EpisodeForger(config)
    episode = open_episode(discover(ep_dir)[0])
    frames = list(forger._frames(episode, StageTimer()))
    gt = SimGroundTruth.load(ep_dir)
    state = np.load(ep_dir / "sim" / "state.npz", allow_pickle=False)
    T_world_base = state["T_world_base"]
    ee_world = np.stack([(T_world_base @ fr3_tcp_pose(q))[:3, 3] for q in state["robot_q"]])
    names = json.loads((ep_dir / "sim" / "scene.json").read_text())["body_names"]
    gripper = [i for i, name in enumerate(names) if name in ("fr3/hand", "fr3/finger1", "fr3/finger2")]
    out = {
        "err3d_cm": [],
        "err3d_moving_cm": [],
        "err2d_moving_px": [],
        "err2d_px": [],
        "fde2d_px": [],
        "ee_vs_fk_cm": [],
        "ee_disp_vs_fk_cm": [],
        "ee_vs_track_cm": [],
        "visible_recall": [],
        "kept_to_end": [],
        "err3d_body": [],
    }
    for q in range(0, 1 if first_only else len(frames) - 8, stride):
        win = frames[q : q + window]
        trace, reason, _ = forger.process_window(episode, win, backend, StageTimer())
        if trace is None:
            out.setdefault("rejected", []).append(reason)
            continue
        # The trace may be smaller than the renders (demo: 128 px): compare in the trace's pixels.
        scale = gt.depth.shape[2] / trace.meta.image_size[0]
        K = np.asarray(trace.meta.K, np.float64)
        grid = trace.to_pixels()[:, 0]
        tracked = gt.track(q, (grid + 0.5) * scale - 0.5, end_frame=q + len(win))
        gt_uvz = geometry.world_to_reference_uvz(tracked.points_world, gt.T_world_cam[q], K)
        gt_vis = gt.visibility(tracked.points_world, q) & tracked.has_surface[:, None]
        times = np.asarray(trace.meta.retarget["source_time"])
        valid = trace.valid
        g = interpolate(gt_uvz, times)
        gv = interpolate(gt_vis[..., None].astype(float), times)[..., 0] > 0.999
        p = trace.uvz.astype(np.float64) * np.array([trace.meta.image_size[0], trace.meta.image_size[1], 1.0])
        mask = trace.visible & gv & valid[None]
        p_xyz = geometry.unproject(p[..., :2], np.maximum(p[..., 2], 1e-6), K)
        g_xyz = geometry.unproject(g[..., :2], np.maximum(g[..., 2], 1e-6), K)
        err3d = 100 * np.linalg.norm(p_xyz - g_xyz, axis=-1)
        out["err3d_cm"].append(err3d[mask])
        # points whose ground truth moves in the image (the arm, the block): must not be frozen
        gt_motion = np.linalg.norm(g[..., :2] - g[:, :1, :2], axis=-1)
        moving = np.where(gv & valid[None], gt_motion, 0.0).max(axis=1) > MOVING_PX * (1 / scale)
        out["err3d_moving_cm"].append(err3d[mask & moving[:, None]])
        out["err2d_moving_px"].append(
            np.linalg.norm(p[..., :2] - g[..., :2], axis=-1)[mask & moving[:, None]]
        )
        bodies = np.array([body_class(names[b]) if b >= 0 else "none" for b in tracked.body])
        out["err3d_body"].append(np.broadcast_to(bodies[:, None], mask.shape)[mask])
        gt_seen = gv & valid[None]
        out["visible_recall"].append([(trace.visible & gt_seen).sum(), gt_seen.sum()])
        always = gv[:, valid].all(axis=1)
        out["kept_to_end"].append([trace.visible[always, int(valid.sum()) - 1].sum(), always.sum()])
        out["err2d_px"].append(np.linalg.norm(p[..., :2] - g[..., :2], axis=-1)[mask])
        last = int(valid.sum()) - 1
        end_ok = mask[:, last]
        out["fde2d_px"].append(np.linalg.norm(p[end_ok, last, :2] - g[end_ok, last, :2], axis=-1))
        if q == 0:  # the appendix check, on the first window of the episode
            T_ref_world = geometry.invert_transform(gt.T_world_cam[q])
            ee_cam = geometry.transform_points(T_ref_world, ee_world[q : q + len(win)])
            ee_pix = geometry.project(ee_cam[:1], K)[0]
            dist = np.linalg.norm(grid - ee_pix, axis=1)
            on_gripper = np.isin(tracked.body, gripper)  # the nearest grid point that lies on the gripper
            n = (
                int(np.argmin(np.where(on_gripper, dist, np.inf)))
                if on_gripper.any()
                else int(np.argmin(dist))
            )
            t_end = times[last]
            ee_end = interpolate(ee_cam[None], np.array([t_end]))[0, 0]
            out["ee_vs_fk_cm"].append(100 * np.abs(p_xyz[n, last] - ee_end))
            # Displacement from the query frame (removes the fixed offset between surface point and TCP).
            out["ee_disp_vs_fk_cm"].append(
                100 * np.abs((p_xyz[n, last] - p_xyz[n, 0]) - (ee_end - ee_cam[0]))
            )
            out["ee_vs_track_cm"].append(100 * np.abs(p_xyz[n, last] - g_xyz[n, last]))
    return out


def summarise(rows: list[dict], tail_cm: float) -> dict:
    def cat(key: str) -> np.ndarray:
        parts = [np.concatenate(r[key]) if r[key] else np.zeros(0) for r in rows]
        return np.concatenate(parts)

    def stack(key: str, width: int) -> np.ndarray:
        parts = [np.stack(r[key]) for r in rows if r[key]]
        return np.concatenate(parts) if parts else np.full((1, width), np.nan)

    err = cat("err3d_cm")
    bodies = np.concatenate([np.concatenate(r["err3d_body"]) for r in rows if r["err3d_body"]])
    tail = err > tail_cm
    names, counts = np.unique(bodies[tail], return_counts=True)
    order = np.argsort(-counts)
    recall = stack("visible_recall", 2).sum(axis=0)
    kept = stack("kept_to_end", 2).sum(axis=0)
    ee_fk, ee_disp, ee_track = (stack(k, 3) for k in ("ee_vs_fk_cm", "ee_disp_vs_fk_cm", "ee_vs_track_cm"))
    return {
        "mean3d_cm": float(err.mean()),
        "median3d_cm": float(np.median(err)),
        "p90_3d_cm": float(np.percentile(err, 90)),
        "p99_3d_cm": float(np.percentile(err, 99)),
        "tail_share_points": float(tail.mean()),
        "tail_share_error": float(err[tail].sum() / max(err.sum(), 1e-12)),
        "tail_bodies": {str(names[i]): int(counts[i]) for i in order[:3]},
        "moving3d_mean_cm": float(cat("err3d_moving_cm").mean()),
        "moving2d_mean_px": float(cat("err2d_moving_px").mean()),
        "moving2d_p90_px": float(np.percentile(cat("err2d_moving_px"), 90)),
        "median2d_px": float(np.median(cat("err2d_px"))),
        "mean2d_px": float(cat("err2d_px").mean()),
        "fde2d_px": float(cat("fde2d_px").mean()),
        "visible_recall": float(recall[0] / max(recall[1], 1)),
        "kept_to_end": float(kept[0] / max(kept[1], 1)),
        "ee_fk_mean": ee_fk.mean(axis=0).tolist(),
        "ee_fk_std": ee_fk.std(axis=0).tolist(),
        "ee_track_mean": ee_track.mean(axis=0).tolist(),
        "ee_disp_mean": ee_disp.mean(axis=0).tolist(),
        "ee_disp_std": ee_disp.std(axis=0).tolist(),
        "rejected": sum(len(r.get("rejected", [])) for r in rows),
        "ee_windows": int(np.isfinite(ee_disp[:, 0]).sum()),
        "episodes": len(rows),
    }


VARIANTS = {
    # name: (backend, compensate, first window only, extra overrides)
    "sensor": ("sensor", True, False, ()),
    "rgbd-odometry": ("rgbd-odometry", True, False, ()),
    "sensor, no compensation": ("sensor", False, False, ()),
    "demo": ("sensor", True, True, DEMO),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root", default="/tmp/simeps", help="folder with fixed/ and handheld/ episode folders"
    )
    parser.add_argument(
        "--generate", type=int, default=0, help="generate this many episodes per camera first"
    )
    parser.add_argument("--task", default="block")
    parser.add_argument("--window", type=int, default=48)
    parser.add_argument("--stride", type=int, default=5)
    parser.add_argument("--json", help="also write the table as JSON here")
    parser.add_argument("--cameras", default="fixed,handheld")
    parser.add_argument("--variants", default="sensor,rgbd-odometry,demo", help=",".join(VARIANTS))
    parser.add_argument("--tail-cm", type=float, default=5.0, help="3D errors above this are the tail")
    parser.add_argument("--no-before", action="store_true", help="skip the 'before' rows")
    parser.add_argument("--set", action="append", default=[], help="extra config overrides (all rows)")
    parser.add_argument("--max-episodes", type=int, default=100)
    parser.add_argument(
        "--ee-per-episode",
        action="store_true",
        help="also print each episode's EE displacement error (first window; '-' where it was rejected)",
    )
    args = parser.parse_args()
    root = Path(args.root)
    if args.generate:
        from tracegen.sim.generate import generate

        for i, camera in enumerate(("fixed", "handheld")):
            generate(args.task, args.generate, 1000 * i, root / camera, camera=camera, progress=False)
    table = []
    print(
        "| camera | variant | tracker | episodes | 3D err median / p90 / mean / p99 (cm) | "
        f"tail > {args.tail_cm:g} cm: points / error share (bodies) | "
        "2D err median / mean (px) | 2D FDE (px) | visible recall / kept to end | "
        "EE displacement vs FK x/y/z mean (std) cm | EE endpoint vs FK x/y/z mean cm | "
        "endpoint vs GT track of that point x/y/z cm | moving points: 3D mean (cm) / 2D mean / p90 (px) | "
        "EE windows |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for camera in args.cameras.split(","):
        eps = sorted(p for p in (root / camera).iterdir() if (p / "meta.json").is_file())[: args.max_episodes]
        for variant in args.variants.split(","):
            backend, compensate, first_only, extra = VARIANTS[variant]
            for label, overrides in (("new", (*args.set, *extra)), ("before", (*args.set, *BEFORE, *extra))):
                if label == "before" and args.no_before:
                    continue
                rows = [
                    episode_errors(
                        ep, backend, compensate, args.window, args.stride, None, overrides, first_only
                    )
                    for ep in eps
                ]
                s = summarise(rows, args.tail_cm)
                table.append({"camera": camera, "variant": variant, "tracker": label, **s})
                disp = " / ".join(
                    f"{m:.2f} ({d:.2f})" for m, d in zip(s["ee_disp_mean"], s["ee_disp_std"], strict=True)
                )
                fk = " / ".join(f"{m:.2f}" for m in s["ee_fk_mean"])
                tr = " / ".join(f"{m:.2f}" for m in s["ee_track_mean"])
                bodies = ", ".join(f"{k} {v}" for k, v in s["tail_bodies"].items())
                print(
                    f"| {camera} | {variant} | {label} | {s['episodes']} | "
                    f"{s['median3d_cm']:.2f} / {s['p90_3d_cm']:.2f} / {s['mean3d_cm']:.2f} / "
                    f"{s['p99_3d_cm']:.1f} | "
                    f"{s['tail_share_points']:.1%} / {s['tail_share_error']:.0%} ({bodies}) | "
                    f"{s['median2d_px']:.2f} / {s['mean2d_px']:.2f} | {s['fde2d_px']:.2f} | "
                    f"{s['visible_recall']:.0%} / {s['kept_to_end']:.0%} | {disp} | {fk} | {tr} | "
                    f"{s['moving3d_mean_cm']:.2f} / {s['moving2d_mean_px']:.2f} / "
                    f"{s['moving2d_p90_px']:.2f} | {s['ee_windows']} |",
                    flush=True,
                )
                if args.ee_per_episode:
                    per = ", ".join(
                        f"{ep.name} "
                        + (
                            " / ".join(f"{v:.2f}" for v in r["ee_disp_vs_fk_cm"][0])
                            if r["ee_disp_vs_fk_cm"]
                            else "-"
                        )
                        for ep, r in zip(eps, rows, strict=True)
                    )
                    print(f"|  | EE displacement per episode (cm): {per} |", flush=True)
    print(
        "\npaper (appendix, 9 real teleoperated episodes, VGGT + TAPIP3D): EE endpoint x/y/z "
        "mean 1.66 / 1.79 / 2.26 cm, std 0.82 / 1.82 / 2.69 cm"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
