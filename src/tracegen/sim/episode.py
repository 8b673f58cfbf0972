"""Write and read simulated episodes in the RGB-D episode folder format (docs/data-format.md §2).

Readers of RGB-D sources see an ordinary episode (meta.json, rgb/, depth/, cameras.npz). The ground
truth lives apart under ``sim/`` so a pipeline cannot use it by accident:

- ``sim/state.npz``: per frame ``qpos`` (T, nq), ``ctrl`` (T, nu), ``body_xpos`` (T, B, 3),
  ``body_xquat`` (T, B, 4 wxyz), ``flexvert_xpos`` (T, V, 3), ``opening`` (T,) gripper command,
  ``attached`` (T, A) grasp-assist state, ``depth_delta`` (T, H, W) int32: the rendered depth in
  units of ``sim_depth_unit_m`` (0.1 mm) stored as frame-to-frame differences (``np.cumsum(axis=0)``
  restores it; :func:`tracegen.sim.state.load_sim_depth` does), ``labels`` (T, H, W) int16
  segmentation (geom id, ngeom + flex id, -1 background),
  ``T_world_base`` (4, 4), ``robot_q`` (T, n_arm), ``gripper_width`` (T,).
- ``sim/scene.json``: body / geom / flex names, ``geom_bodyid``, flex topology, robot element names
  (joints, actuators, TCP site), grasp-assist bodies, the task layout and the success details.
- ``sim/model.xml``: the compiled scene as MJCF (reload with ``mujoco.MjModel.from_xml_path``).

Beside the cameras, ``robot.npz`` holds what a real robot logs too (its proprioception, not scene ground
truth): ``tcp_world`` (T, 3), the tool centre point in the world frame per frame (metres); not for the
hand stand-in (:data:`NO_PROPRIOCEPTION`).

The episode is written into a hidden temporary folder and renamed when complete, so an interrupted run
leaves no partial episode and a resumed run can skip finished ones.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.errors import InputError, TracegenError
from tracegen.io import atomic_write_text, open_npz, read_json, to_jsonable
from tracegen.sim.state import SIM_DEPTH_UNIT_M, encode_sim_depth, flex_topology

RGBD_FORMAT = "tracegen.rgbd"
RGBD_VERSION = 1
SIM_STATE_VERSION = 1
NO_PROPRIOCEPTION = ("hand",)
"""Embodiments whose episodes get no ``robot.npz``: a human video logs no end-effector (the hand stand-in
plays one), so forged human data must not carry a track real human videos would not have."""


def _names(model, kind, count: int) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, kind, i) or "" for i in range(count)]


def tcp_positions(model, qpos: np.ndarray, tcp_site: str) -> np.ndarray:
    """(T, 3) world position of the site ``tcp_site`` for each row of ``qpos`` (T, nq): forward kinematics."""
    import mujoco

    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, tcp_site)
    if site < 0:
        raise InputError(f"tcp_positions: the model has no site {tcp_site!r}")
    data = mujoco.MjData(model)
    out = np.empty((len(qpos), 3))
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[i] = data.site_xpos[site]
    return out


def write_episode(env, out_dir: str | Path, result, extra: dict[str, Any] | None = None) -> Path:
    """Write ``env``'s recording (render=True) and rollout ``result`` to the folder ``out_dir`` atomically."""
    import cv2
    import mujoco

    rec = env.recording
    if not rec.frames or len(rec.frames) != rec.num_frames:
        raise InputError("write_episode: the env must be recorded with render=True")
    out = Path(out_dir)
    if env.model.ngeom + env.model.nflex >= np.iinfo(np.int16).max:
        raise InputError(f"write_episode: {env.model.ngeom} geoms do not fit the int16 segmentation labels")
    if out.exists():
        raise InputError(f"{out}: episode folder already exists")
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "rgb").mkdir(parents=True)
    (tmp / "depth").mkdir()
    (tmp / "sim").mkdir()
    r = env.config.render
    unit = r.depth_unit_m
    max_depth = np.iinfo(np.uint16).max * unit
    for i, frame in enumerate(rec.frames):
        d = np.where(frame.depth < max_depth, frame.depth, 0.0)
        for path, image in (
            (tmp / "rgb" / f"{i:06d}.png", frame.rgb[..., ::-1]),
            (tmp / "depth" / f"{i:06d}.png", np.rint(d / unit).astype(np.uint16)),
        ):
            if not cv2.imwrite(str(path), image):
                raise TracegenError(f"{path}: could not write the PNG (disk full or not writable?)")
    np.savez_compressed(tmp / "cameras.npz", K=np.stack(rec.K), T_world_cam=np.stack(rec.T_world_cam))
    m = env.model
    robot = env.robot
    qpos = np.stack(rec.qpos)
    if env.robot_spec.name not in NO_PROPRIOCEPTION:
        np.savez_compressed(tmp / "robot.npz", tcp_world=tcp_positions(m, qpos, env.robot_spec.tcp_site))
    np.savez_compressed(
        tmp / "sim" / "state.npz",
        version=np.array(SIM_STATE_VERSION),
        qpos=qpos,
        ctrl=np.stack(rec.ctrl),
        body_xpos=np.stack(rec.body_xpos),
        body_xquat=np.stack(rec.body_xquat),
        flexvert_xpos=np.stack(rec.flexvert_xpos),
        opening=np.asarray(rec.opening),
        attached=np.stack(rec.attached),
        depth_delta=encode_sim_depth(np.stack([f.depth for f in rec.frames])),
        sim_depth_unit_m=np.array(SIM_DEPTH_UNIT_M),
        labels=np.stack([f.labels for f in rec.frames]).astype(np.int16),
        T_world_base=env.T_world_base(),
        robot_q=qpos[:, robot.arm_qpos],
        gripper_width=qpos[:, robot.finger_qpos].sum(axis=1)
        if len(robot.finger_qpos)
        else np.zeros(len(qpos)),
    )
    obj = mujoco.mjtObj
    topo = flex_topology(m)
    rs = env.robot_spec
    scene = {
        "version": SIM_STATE_VERSION,
        "body_names": _names(m, obj.mjOBJ_BODY, m.nbody),
        "geom_names": _names(m, obj.mjOBJ_GEOM, m.ngeom),
        "flex_names": _names(m, obj.mjOBJ_FLEX, m.nflex),
        "geom_bodyid": m.geom_bodyid.tolist(),
        "flex_vertadr": topo["flex_vertadr"],
        "flex_elem": [e.tolist() for e in topo["flex_elem"]],
        "label_encoding": "geom id; ngeom + flex id for cloth; -1 background",
        "robot": {
            "name": rs.name,
            "base_body": rs.base_body,
            "arm_joints": list(rs.arm_joints),
            "arm_actuators": list(rs.arm_actuators),
            "finger_joints": list(rs.finger_joints),
            "tcp_site": rs.tcp_site,
            "flange_site": rs.flange_site,
            "hand_body": rs.hand_body,
            "arm_qpos_index": robot.arm_qpos.tolist(),
        },
        "grasp_bodies": env.grasp_bodies,
        "layout": env.layout,
        "success_detail": result.detail,
        "timestep_s": float(m.opt.timestep),
    }
    atomic_write_text(tmp / "sim" / "scene.json", json.dumps(to_jsonable(scene)))
    atomic_write_text(tmp / "sim" / "model.xml", env.spec.to_xml())
    meta = {
        "format": RGBD_FORMAT,
        "version": RGBD_VERSION,
        "fps": env.config.physics.fps,
        "width": r.width,
        "height": r.height,
        "num_frames": rec.num_frames,
        "depth_unit_m": unit,
        "instructions": list(env.instructions),
        "events": [_event_json(env, label, s, e) for label, s, e in rec.events],
        "task": env.task.name,
        "embodiment": rs.name,
        "camera": env.camera.kind,
        "source": "sim",
        "seed": env.seed,
        "success": bool(result.success),
        "subtask_success": [bool(x) for x in result.subtasks],
        "subtask_names": list(env.task.subtask_names),
        "subtask_instructions": [
            list(env.task.subtask_instructions(env.layout, k, env.instructions))
            for k in range(env.task.num_subtasks)
        ],
        "starts_grasped": env.task.starts_grasped,
        **(extra or {}),
    }
    atomic_write_text(tmp / "meta.json", json.dumps(to_jsonable(meta), indent=1))
    os.replace(tmp, out)
    return out


def _event_json(env: Any, label: str, start: int, end: int) -> dict[str, Any]:
    """One recorded event for ``meta.json``; a subtask's span (``subtask:NAME``) also carries that
    subtask's instructions, which TraceForge gives the windows forged inside it."""
    out: dict[str, Any] = {"label": label, "start": int(start), "end": int(end)}
    name = label.removeprefix("subtask:")
    if label.startswith("subtask:") and name in env.task.subtask_names:
        k = list(env.task.subtask_names).index(name)
        out["instructions"] = list(env.task.subtask_instructions(env.layout, k, env.instructions))
    return out


@dataclass
class Episode:
    """An RGB-D episode read back: rgb (T, H, W, 3) uint8, depth (T, H, W) float32 m, K, T_world_cam, meta."""

    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray | None
    T_world_cam: np.ndarray | None
    meta: dict[str, Any]


def read_episode(episode_dir: str | Path) -> Episode:
    """Read the public part of an episode folder (no ``sim/`` ground truth)."""
    import cv2

    root = Path(episode_dir)
    meta_path = root / "meta.json"
    if not meta_path.is_file():
        raise InputError(f"{root}: not an RGB-D episode folder (no meta.json)")
    meta = read_json(meta_path, "episode metadata")
    known = isinstance(meta, dict) and meta.get("format") == RGBD_FORMAT
    if not known or int(meta.get("version", 0)) > RGBD_VERSION:
        raise InputError(f"{meta_path}: expected format {RGBD_FORMAT} version <= {RGBD_VERSION}")
    n = int(meta["num_frames"])
    rgb = []
    for i in range(n):
        img = cv2.imread(str(root / "rgb" / f"{i:06d}.png"), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{root}: missing or unreadable rgb/{i:06d}.png")
        rgb.append(img[..., ::-1])
    depth = None
    if (root / "depth").is_dir():
        frames = []
        for i in range(n):
            d = cv2.imread(str(root / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            if d is None or d.dtype != np.uint16:
                raise InputError(f"{root}: missing or non-uint16 depth/{i:06d}.png")
            frames.append(d.astype(np.float32) * float(meta["depth_unit_m"]))
        depth = np.stack(frames)
    K = T = None
    if (root / "cameras.npz").is_file():
        with open_npz(root / "cameras.npz", "cameras") as c:
            K = np.asarray(c["K"]) if "K" in c.files else None
            T = np.asarray(c["T_world_cam"]) if "T_world_cam" in c.files else None
    return Episode(np.stack(rgb), depth, K, T, meta)


def episode_done(episode_dir: str | Path) -> bool:
    """Whether a complete episode exists at ``episode_dir`` (used to resume generation)."""
    return (Path(episode_dir) / "meta.json").is_file() and (Path(episode_dir) / "sim" / "state.npz").is_file()
