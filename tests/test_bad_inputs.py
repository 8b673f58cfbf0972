"""Bad inputs across every verb (issue 14): one line naming the input, no traceback, nothing left behind.

A table of CLI cases runs in-process through ``tracegen.cli.main`` on tiny files made once per module.
Each case asserts the exit status, that stderr holds exactly one line (``tracegen VERB: error: ...``)
that contains the case's needle (the input's name or the flag), that no traceback was printed, and that
no output appeared (fresh output paths stay absent, existing folders keep their listing). Hypothesis then
fuzzes the JSON / NPZ / PNG readers: arbitrary bytes give an InputError naming the file or a value.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tracegen import cli
from tracegen.errors import InputError, TracegenError

W, H = 16, 12
K_GOOD = [[20.0, 0.0, 8.0], [0.0, 20.0, 6.0], [0.0, 0.0, 1.0]]
T_GOOD = [[1.0, 0.0, 0.0, 0.3], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.2], [0.0, 0.0, 0.0, 1.0]]


def _png(path: Path, array: np.ndarray) -> Path:
    import cv2

    assert cv2.imwrite(str(path), array)
    return path


def _json(path: Path, value) -> Path:
    path.write_text(json.dumps(value))
    return path


def _trace(path: Path, depth: bool = True, K: bool = True) -> Path:
    from tracegen.trace import Trace, TraceMeta, TraceSpec

    spec = TraceSpec(grid_size=4, horizon=4)
    n, t = spec.grid_size**2, spec.horizon + 1
    u, v = np.meshgrid(np.linspace(0, W - 1, 4), np.linspace(0, H - 1, 4))
    uv = np.repeat(np.stack([u.ravel(), v.ravel()], -1)[:, None], t, axis=1)
    uv[:, :, 0] += np.linspace(0, 3, t)[None]
    meta = TraceMeta(image_size=(W, H), K=np.array(K_GOOD) if K else None)
    trace = Trace.from_pixels(uv, np.full((n, t), 0.8) if depth else None, meta)
    return trace.save(path)


@pytest.fixture(scope="module")
def f(tmp_path_factory) -> dict[str, str]:
    """Every input file the cases name, made once: good ones and one of each kind of damage."""
    from tracegen.config import to_dict
    from tracegen.forge.synthetic import make_scene, write_rgbd_episode
    from tracegen.train.config import load_train_config

    root = tmp_path_factory.mktemp("bad_inputs")
    p: dict[str, Path] = {}
    rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    p["rgb"] = _png(root / "rgb.png", rgb)
    p["txt"] = root / "notes.txt"
    p["txt"].write_text("not an image\n")
    p["trunc_png"] = root / "trunc.png"
    p["trunc_png"].write_bytes(p["rgb"].read_bytes()[:40])
    p["d16"] = _png(root / "d16.png", np.full((H, W), 800, np.uint16))
    p["d8"] = _png(root / "d8.png", np.full((H, W), 80, np.uint8))
    p["d16_small"] = _png(root / "d16_small.png", np.full((H // 2, W // 2), 800, np.uint16))
    p["d_huge"] = root / "d_huge.npy"
    np.save(p["d_huge"], np.full((H, W), 1e6, np.float32))
    p["d_zero"] = root / "d_zero.npy"
    np.save(p["d_zero"], np.zeros((H, W), np.float32))
    p["d_pickle"] = root / "d_pickle.npy"
    np.save(p["d_pickle"], np.array([{"a": 1}], dtype=object), allow_pickle=True)
    p["K"] = _json(root / "K.json", {"K": K_GOOD})
    p["K_cx"] = _json(root / "K_cx.json", {"fx": 20, "fy": 20, "cx": 1e9, "cy": 6})
    p["K_bool"] = _json(root / "K_bool.json", {"K": [[True, False, True], [False, True, True], [0, 0, 1]]})
    p["K_utf"] = root / "K_utf.json"
    p["K_utf"].write_bytes(b'{"K": "\xff\xfe"}')
    p["K_json"] = root / "K_json.json"
    p["K_json"].write_text('{"K": [[20, 0, 8],')
    p["K_shape"] = _json(root / "K_shape.json", [1, 2, 3])
    p["K_neg"] = _json(root / "K_neg.json", {"fx": -20, "fy": 20, "cx": 8, "cy": 6})
    p["K_nan"] = root / "K_nan.json"
    p["K_nan"].write_text('{"K": [[NaN, 0, 8], [0, 20, 6], [0, 0, 1]]}')
    p["T"] = _json(root / "T.json", {"T_base_cam": T_GOOD})
    p["T_shear"] = _json(root / "T_shear.json", [[1, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    p["T_row"] = _json(root / "T_row.json", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])
    p["T_scale"] = _json(root / "T_scale.json", [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 0.25, 0], [0, 0, 0, 1]])
    p["T_nan"] = root / "T_nan.json"
    p["T_nan"].write_text("[[NaN,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]")
    p["T_utf"] = root / "T_utf.json"
    p["T_utf"].write_bytes(b"\xff\xfe[[1,0,0,0]]")
    p["T_key"] = _json(root / "T_key.json", {"pose": T_GOOD})
    p["T_bool"] = _json(root / "T_bool.json", [[True, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    p["T_3x3"] = _json(root / "T_3x3.json", K_GOOD)
    p["trace"] = _trace(root / "trace.npz")
    p["trace_2d"] = _trace(root / "trace_2d.npz", depth=False)
    p["trace_noK"] = _trace(root / "trace_noK.npz", K=False)
    p["trace_trunc"] = root / "trace_trunc.npz"
    p["trace_trunc"].write_bytes(p["trace"].read_bytes()[:200])
    p["trace_keys"] = root / "trace_keys.npz"
    np.savez(p["trace_keys"], a=np.zeros(3))
    p["trace_pickle"] = root / "trace_pickle.npz"
    with np.load(p["trace"]) as good:
        arrays = {k: good[k] for k in good.files}
    np.savez(p["trace_pickle"], **{**arrays, "uvz": np.array([{"x": 1}], dtype=object)})
    p["ckpt"] = root / "ckpt"
    p["ckpt"].mkdir()
    p["ckpt_utf"] = root / "ckpt_utf"
    p["ckpt_utf"].mkdir()
    (p["ckpt_utf"] / "model.safetensors").write_bytes(b"")
    (p["ckpt_utf"] / "config.json").write_bytes(b'{"_class_name": "\xff"}')
    p["yaml_nan"] = root / "nan.yaml"
    p["yaml_nan"].write_text("lift:\n  min_visible_fraction: .nan\n")
    p["existing"] = root / "existing"
    p["existing"].mkdir()
    (p["existing"] / "old.txt").write_text("keep me\n")
    (p["existing"] / "plan.json").write_text("{}\n")
    p["afile"] = root / "afile.bin"
    p["afile"].write_bytes(b"x")
    p["rgbd"] = root / "rgbd"
    write_rgbd_episode(make_scene(num_frames=6, size=(32, 24), seed=0), p["rgbd"] / "ep0")
    p["yaml_utf"] = root / "bad_utf.yaml"
    p["yaml_utf"].write_bytes(b"tracking:\n  backend: \xff\n")
    p["yaml_list"] = root / "list.yaml"
    p["yaml_list"].write_text("- a\n- b\n")
    p["data"] = root / "data"
    p["data"].mkdir()
    (p["data"] / "dataset.json").write_text("{}\n")
    p["run_other"] = root / "run_other"
    p["run_other"].mkdir()
    other = load_train_config("tiny", [f"data.paths=['{root / 'elsewhere'}']"])
    _json(p["run_other"] / "train_config.json", to_dict(other))
    p["corpus_empty"] = root / "corpus_empty"
    p["corpus_empty"].mkdir()
    p["corpus_bad"] = root / "corpus_bad"
    (p["corpus_bad"] / "ep0").mkdir(parents=True)
    (p["corpus_bad"] / "ep0" / "meta.json").write_bytes(b"\xff\xfe")
    p["readonly"] = root / "readonly"
    p["readonly"].mkdir()
    return {k: str(v) for k, v in p.items()}


@dataclass(frozen=True)
class Case:
    """argv (``{name}`` = a fixture file, ``{tmp}`` = this case's own empty folder), expected exit status,
    a needle the one error line must contain, paths that must stay absent, folders that must not change."""

    id: str
    argv: str
    needle: str
    code: int = 1
    absent: tuple[str, ...] = ("{tmp}/out",)
    unchanged: tuple[str, ...] = field(default=())


PREDICT = "predict --checkpoint {ckpt} --instruction 'push it' --out {tmp}/out --rgb {rgb}"
WITH_DEPTH = PREDICT + " --depth {d16} --depth-unit mm --K {K}"
EXECUTE = "execute {trace} --T-base-cam {T} --out {tmp}/out/plan"
FORGE = "forge {rgbd} -o {tmp}/out --config tiny --quiet"
TRAIN = "train --data {data} --out {tmp}/out --no-progress"
WARMUP = "warmup --from {ckpt} --data {data} --out {tmp}/out --no-progress"
EVAL = "sim eval --task block --config tiny"
SHOW = "sim show --task block --config tiny --out {tmp}/out/sheet.png"
GENERATE = "sim generate --task block --config tiny --out {tmp}/out"

CASES = [
    # ---------------------------------------------------------------- predict: image, depth, K, settings
    Case(
        "predict-rgb-missing",
        "predict --checkpoint {ckpt} --instruction x --out {tmp}/out --rgb {tmp}/no.png",
        "no.png",
    ),
    Case("predict-rgb-not-image", PREDICT.replace("{rgb}", "{txt}"), "notes.txt: not a readable image"),
    Case("predict-rgb-truncated", PREDICT.replace("{rgb}", "{trunc_png}"), "trunc.png"),
    Case("predict-depth-8bit", PREDICT + " --depth {d8} --depth-unit mm --K {K}", "d8.png: 8-bit depth"),
    Case(
        "predict-depth-mm-as-m",
        PREDICT + " --depth {d16} --depth-unit m --K {K}",
        "d16.png (unit m): median depth",
    ),
    Case("predict-depth-1e6-m", PREDICT + " --depth {d_huge} --depth-unit m --K {K}", "d_huge.npy (unit m)"),
    Case("predict-depth-no-unit", PREDICT + " --depth {d16} --K {K}", "d16.png: state the depth unit"),
    Case("predict-depth-unit-furlong", PREDICT + " --depth {d16} --depth-unit furlong --K {K}", "furlong"),
    Case(
        "predict-depth-unit-negative", PREDICT + " --depth {d16} --depth-unit=-1 --K {K}", "positive number"
    ),
    Case(
        "predict-depth-size", PREDICT + " --depth {d16_small} --depth-unit mm --K {K}", "d16_small.png: size"
    ),
    Case(
        "predict-depth-all-zero", PREDICT + " --depth {d_zero} --depth-unit m --K {K}", "no valid depth pixel"
    ),
    Case("predict-depth-pickle", PREDICT + " --depth {d_pickle} --depth-unit m --K {K}", "d_pickle.npy"),
    Case("predict-depth-not-png", PREDICT + " --depth {txt} --depth-unit mm --K {K}", "notes.txt"),
    Case("predict-depth-without-K", PREDICT + " --depth {d16} --depth-unit mm", "missing K"),
    Case("predict-unit-without-depth", PREDICT + " --depth-unit mm", "--depth-unit given without --depth"),
    Case("predict-K-cx-1e9", WITH_DEPTH.replace("{K}", "{K_cx}"), "K_cx.json: principal point"),
    Case("predict-K-booleans", WITH_DEPTH.replace("{K}", "{K_bool}"), "K_bool.json: K: expected numbers"),
    Case("predict-K-not-utf8", WITH_DEPTH.replace("{K}", "{K_utf}"), "K_utf.json"),
    Case(
        "predict-K-bad-json", WITH_DEPTH.replace("{K}", "{K_json}"), "K_json.json: intrinsics: not valid JSON"
    ),
    Case(
        "predict-K-missing",
        WITH_DEPTH.replace("{K}", "{tmp}/noK.json"),
        "noK.json: intrinsics file not found",
    ),
    Case("predict-K-shape", WITH_DEPTH.replace("{K}", "{K_shape}"), "K_shape.json"),
    Case("predict-K-negative-focal", WITH_DEPTH.replace("{K}", "{K_neg}"), "K_neg.json: focal lengths"),
    Case("predict-K-nan", WITH_DEPTH.replace("{K}", "{K_nan}"), "K_nan.json: intrinsics contain NaN"),
    Case("predict-guidance-nan", PREDICT + " --guidance nan", "--guidance"),
    Case("predict-guidance-negative", PREDICT + " --guidance=-2", "--guidance"),
    Case("predict-samples-0", PREDICT + " --samples 0", "--samples"),
    Case("predict-steps-0", PREDICT + " --steps 0", "--steps"),
    Case("predict-seed-negative", PREDICT + " --seed=-1", "--seed"),
    Case("predict-device-no-such-gpu", PREDICT + " --device cuda:99", "device 'cuda:99'"),
    Case("predict-device-unknown", PREDICT + " --device tpu", "device 'tpu'"),
    Case("predict-blank-instruction", PREDICT.replace("'push it'", "'   '"), "instruction"),
    Case("predict-instruction-not-utf8", PREDICT.replace("'push it'", "'push \udcff'"), "not valid UTF-8"),
    Case(
        "predict-out-is-file",
        PREDICT.replace("{tmp}/out", "{afile}"),
        "afile.bin: exists and is not a folder",
        absent=(),
    ),
    Case(
        "predict-out-under-file",
        PREDICT.replace("{tmp}/out", "{afile}/out"),
        "is a file, not a folder",
        absent=(),
    ),
    Case(
        "predict-out-existing",
        PREDICT.replace("{tmp}/out", "{existing}"),
        "pass --overwrite",
        absent=(),
        unchanged=("{existing}",),
    ),
    Case(
        "predict-out-in-checkpoint",
        PREDICT.replace("{tmp}/out", "{ckpt}/pred"),
        "inside the input",
        absent=("{ckpt}/pred",),
    ),
    Case("predict-checkpoint-empty", PREDICT, "ckpt: no model.safetensors"),
    Case(
        "predict-ckpt-config-not-utf8", PREDICT.replace("{ckpt}", "{ckpt_utf}"), "config.json: not valid JSON"
    ),
    Case(
        "predict-checkpoint-missing",
        PREDICT.replace("{ckpt}", "{tmp}/nockpt"),
        "nockpt: checkpoint folder not found",
    ),
    # ---------------------------------------------------------------- execute: trace, pose, output stem
    Case("execute-trace-missing", EXECUTE.replace("{trace}", "{tmp}/no.npz"), "no.npz: trace file not found"),
    Case(
        "execute-trace-truncated",
        EXECUTE.replace("{trace}", "{trace_trunc}"),
        "trace_trunc.npz: cannot read trace",
    ),
    Case("execute-trace-text", EXECUTE.replace("{trace}", "{txt}"), "notes.txt: cannot read trace"),
    Case(
        "execute-trace-foreign-npz", EXECUTE.replace("{trace}", "{trace_keys}"), "not a tracegen trace file"
    ),
    Case("execute-trace-pickle", EXECUTE.replace("{trace}", "{trace_pickle}"), "trace_pickle.npz"),
    Case(
        "execute-trace-2d", EXECUTE.replace("{trace}", "{trace_2d}"), "trace_2d.npz: the trace has no depth"
    ),
    Case("execute-trace-no-K", EXECUTE.replace("{trace}", "{trace_noK}"), "trace_noK.npz: missing K"),
    Case(
        "execute-T-missing", EXECUTE.replace("{T}", "{tmp}/noT.json"), "noT.json: T_base_cam file not found"
    ),
    Case(
        "execute-T-shear",
        EXECUTE.replace("{T}", "{T_shear}"),
        "T_shear.json: rotation block is not orthonormal",
    ),
    Case("execute-T-bottom-row", EXECUTE.replace("{T}", "{T_row}"), "T_row.json: last row"),
    Case("execute-T-scale", EXECUTE.replace("{T}", "{T_scale}"), "T_scale.json"),
    Case("execute-T-nan", EXECUTE.replace("{T}", "{T_nan}"), "T_nan.json: transform contains NaN"),
    Case(
        "execute-T-not-utf8",
        EXECUTE.replace("{T}", "{T_utf}"),
        "T_utf.json: cannot read T_base_cam (not UTF-8",
    ),
    Case("execute-T-wrong-key", EXECUTE.replace("{T}", "{T_key}"), "T_key.json: expected a key 'T_base_cam'"),
    Case(
        "execute-T-booleans", EXECUTE.replace("{T}", "{T_bool}"), "T_bool.json: T_base_cam: expected numbers"
    ),
    Case("execute-T-3x3", EXECUTE.replace("{T}", "{T_3x3}"), "T_3x3.json: T_base_cam must be a 4x4"),
    Case("execute-out-folder-slash", EXECUTE.replace("{tmp}/out/plan", "{tmp}/out/"), "not a folder"),
    Case(
        "execute-out-existing-dir",
        EXECUTE.replace("{tmp}/out/plan", "{existing}"),
        "not a folder",
        absent=(),
        unchanged=("{existing}",),
    ),
    Case(
        "execute-out-existing-stem",
        EXECUTE.replace("{tmp}/out/plan", "{existing}/plan"),
        "pass --overwrite",
        absent=(),
        unchanged=("{existing}",),
    ),
    Case(
        "execute-out-under-file",
        EXECUTE.replace("{tmp}/out/plan", "{afile}/plan"),
        "is a file, not a folder",
        absent=(),
    ),
    Case("execute-opening", EXECUTE + " --opening 2", "opening"),
    Case(
        "execute-depth-mm-as-m", EXECUTE + " --depth {d16} --depth-unit m", "d16.png (unit m): median depth"
    ),
    Case("execute-depth-8bit", EXECUTE + " --depth {d8} --depth-unit mm", "d8.png: 8-bit"),
    Case(
        "execute-reference-without-depth",
        EXECUTE + " --reference-depth {d16} --depth-unit mm",
        "--reference-depth needs --depth",
    ),
    Case("execute-config-unknown", EXECUTE + " --config nope", "config 'nope'"),
    Case("execute-set-unknown", EXECUTE + " --set nope=1", "nope"),
    Case("execute-q0-count", EXECUTE + " --q0 1,2", "q0"),
    Case("execute-q0-not-utf8", EXECUTE + " --q0 {K_utf}", "K_utf.json: cannot read q0 (not UTF-8"),
    # ---------------------------------------------------------------- forge: run directory, arguments, config
    Case("forge-source-missing", "forge {tmp}/nothing -o {tmp}/out", "nothing: no such file or folder"),
    Case(
        "forge-out-inside-source",
        FORGE.replace("{tmp}/out", "{rgbd}/forged"),
        "inside the input",
        absent=("{rgbd}/forged",),
        unchanged=("{rgbd}",),
    ),
    Case(
        "forge-out-is-source",
        FORGE.replace("{tmp}/out", "{rgbd}"),
        "inside the input",
        absent=(),
        unchanged=("{rgbd}",),
    ),
    Case(
        "forge-out-holds-source",
        "forge {rgbd}/ep0 -o {rgbd} --overwrite",
        "holds the input",
        absent=(),
        unchanged=("{rgbd}",),
    ),
    Case("forge-out-is-file", FORGE.replace("{tmp}/out", "{afile}"), "exists and is not a folder", absent=()),
    Case(
        "forge-out-existing",
        FORGE.replace("{tmp}/out", "{existing}"),
        "pass --resume",
        absent=(),
        unchanged=("{existing}",),
    ),
    Case("forge-resume-and-overwrite", FORGE + " --resume --overwrite", "pass one of them"),
    Case(
        "forge-depth-unit-furlong",
        FORGE + " --depth-unit furlong",
        "--depth-unit: unknown depth unit 'furlong'",
    ),
    Case("forge-workers-negative", FORGE + " --workers=-1", "--workers"),
    Case("forge-fps-negative", FORGE + " --fps=-10", "--fps"),
    Case("forge-device-no-such-gpu", FORGE + " --device cuda:99", "device 'cuda:99'"),
    Case("forge-previews-negative", FORGE + " --previews=-1", "--previews"),
    Case("forge-query-stride-0", FORGE + " --set tracking.query_stride=0", "tracking.query_stride"),
    Case("forge-window-negative", FORGE + " --set tracking.window_frames=-5", "tracking.window_frames"),
    Case("forge-visible-nan", FORGE + " --set lift.min_visible_fraction=nan", "lift.min_visible_fraction"),
    Case("forge-visible-above-1", FORGE + " --set lift.min_visible_fraction=2", "lift.min_visible_fraction"),
    Case("forge-max-side-0", FORGE + " --set sampling.max_side=0", "sampling.max_side"),
    Case("forge-compression-bogus", FORGE + " --set writer.compression=bogus", "writer.compression"),
    Case("forge-depth-range-reversed", FORGE + " --set depth_pose.depth_range_m=[5,1]", "depth_range_m"),
    Case("forge-set-no-equals", FORGE + " --set tracking.backend", "expected key=value"),
    Case("forge-config-missing", FORGE + " --config {tmp}/none.yaml", "none.yaml: not found"),
    Case(
        "forge-config-not-utf8", FORGE + " --config {yaml_utf}", "bad_utf.yaml: cannot read config (not UTF-8"
    ),
    Case(
        "forge-config-yaml-nan",
        FORGE + " --config {yaml_nan}",
        "lift.min_visible_fraction: expected a finite",
    ),
    Case("forge-config-list", FORGE + " --config {yaml_list}", "list.yaml: expected a mapping"),
    Case("forge-source-name-two", "forge {rgbd} {rgbd}/ep0 -o {tmp}/out --source-name x", "--source-name"),
    Case(
        "forge-cotracker-no-repo",
        FORGE + " --tracker cotracker3 --set tracking.cotracker_repo={tmp}/co",
        "co: folder not found",
    ),
    # ---------------------------------------------------------------- train / warmup
    Case("train-lr-nan", TRAIN + " --lr nan", "optim.lr: expected a finite number"),
    Case("train-lr-negative", TRAIN + " --lr=-1", "optim.lr: expected a value > 0"),
    Case("train-seed-negative", TRAIN + " --seed=-1", "seed: expected a value >= 0"),
    Case("train-workers-negative", TRAIN + " --workers=-1", "num_workers"),
    Case("train-steps-0", TRAIN + " --steps 0", "steps"),
    Case("train-val-fraction-nan", TRAIN + " --val-fraction nan", "val_fraction"),
    Case("train-betas", TRAIN + " --set optim.betas=[2,0.5]", "optim.betas"),
    Case("train-config-unknown", TRAIN + " --config nope", "config 'nope'"),
    Case(
        "train-out-is-data",
        "train --data {data} --out {data} --no-progress",
        "inside the input",
        absent=(),
        unchanged=("{data}",),
    ),
    Case(
        "train-out-inside-data",
        "train --data {data} --out {data}/run --no-progress",
        "inside the input",
        absent=("{data}/run",),
    ),
    Case(
        "train-out-existing",
        TRAIN.replace("{tmp}/out", "{existing}"),
        "pass --resume",
        absent=(),
        unchanged=("{existing}",),
    ),
    Case("train-out-is-file", TRAIN.replace("{tmp}/out", "{afile}"), "exists and is not a folder", absent=()),
    Case(
        "train-resume-other-data",
        TRAIN.replace("{tmp}/out", "{run_other}") + " --resume",
        "data.paths",
        absent=(),
        unchanged=("{run_other}",),
    ),
    Case("train-resume-and-overwrite", TRAIN + " --resume --overwrite", "pass one of them"),
    Case(
        "train-data-missing",
        "train --data {tmp}/nodata --out {tmp}/out --no-progress",
        "dataset directory not found",
    ),
    Case("warmup-lr-nan", WARMUP + " --lr nan", "optim.lr"),
    Case(
        "warmup-out-in-checkpoint",
        WARMUP.replace("{tmp}/out", "{ckpt}/warm"),
        "inside the input",
        absent=("{ckpt}/warm",),
    ),
    Case(
        "warmup-scratch-needs-model",
        "warmup --from scratch --data {data} --out {tmp}/out",
        "--from scratch needs --model",
    ),
    # ---------------------------------------------------------------- sim
    Case("sim-eval-episodes-0", EVAL + " --episodes 0", "--episodes"),
    Case("sim-eval-replan-negative", EVAL + " --replan-every=-5", "--replan-every"),
    Case("sim-eval-track-only-without-checkpoint", EVAL + " --track-only", "--track-only"),
    Case("sim-eval-no-render-checkpoint", EVAL + " --no-render --checkpoint {ckpt}", "--no-render"),
    Case(
        "sim-eval-json-folder", EVAL + " --out {existing}/", "a folder", absent=(), unchanged=("{existing}",)
    ),
    Case("sim-eval-policy-not-factory", EVAL + " --policy os:sep --episodes 1 --no-render", "not a factory"),
    Case(
        "sim-eval-policy-missing-module",
        EVAL + " --policy nowhere_mod:f --episodes 1 --no-render",
        "cannot import",
    ),
    Case("sim-eval-task-unknown", "sim eval --task juggling --no-render", "juggling"),
    Case("sim-eval-seed-negative", EVAL + " --seed=-1", "--seed"),
    Case("sim-eval-device-without-model", EVAL + " --policy expert --device cuda:99", "a local model"),
    Case("sim-eval-device-no-such-gpu", EVAL + " --checkpoint {ckpt} --device cuda:99", "device 'cuda:99'"),
    Case("sim-eval-workers-0", EVAL + " --workers 0", "--workers"),
    Case("sim-eval-both-sources", EVAL + " --checkpoint {ckpt} --server http://127.0.0.1:1", "pass one"),
    Case("sim-show-out-txt", SHOW.replace("sheet.png", "sheet.txt"), "ending in .png"),
    Case("sim-show-frames-0", SHOW + " --frames 0", "--frames"),
    Case("sim-show-grid-0", SHOW + " --grid-size 0", "--grid-size"),
    Case(
        "sim-show-episode-missing",
        "sim show --episode {tmp}/noep --out {tmp}/out/s.png",
        "noep: not an RGB-D episode",
    ),
    Case("sim-show-both", SHOW + " --episode {tmp}/noep", "exactly one of --task or --episode"),
    Case("sim-generate-episodes-0", GENERATE + " --episodes 0", "--episodes"),
    Case("sim-generate-workers-negative", GENERATE + " --workers=-1", "--workers"),
    Case("sim-generate-width-nan", GENERATE + " --set render.width=nan", "render.width"),
    Case("sim-generate-config-unknown", GENERATE + " --config nope", "nope"),
    Case(
        "sim-corpus-check-missing",
        "sim corpus --check --out {tmp}/nocorpus",
        "nocorpus: corpus folder not found",
        absent=("{tmp}/nocorpus",),
    ),
    Case(
        "sim-corpus-check-empty",
        "sim corpus --check --out {corpus_empty}",
        "no finished episode",
        absent=(),
        unchanged=("{corpus_empty}",),
    ),
    Case(
        "sim-corpus-check-corrupt",
        "sim corpus --check --out {corpus_bad}",
        "meta.json: cannot read episode metadata",
        absent=(),
        unchanged=("{corpus_bad}",),
    ),
    Case("sim-corpus-episodes-0", "sim corpus --out {tmp}/out --episodes 0 --config tiny", "--episodes"),
    Case("sim-corpus-workers-0", "sim corpus --out {tmp}/out --workers 0 --config tiny", "--workers"),
    Case("sim-corpus-seed-negative", "sim corpus --out {tmp}/out --seed=-3 --config tiny", "--seed"),
    # ---------------------------------------------------------------- view / export / serve / demo
    Case("view-source-missing", "view {tmp}/nothing -o {tmp}/out.rrd", "nothing", absent=("{tmp}/out.rrd",)),
    Case(
        "view-trace-truncated",
        "view {trace_trunc} -o {tmp}/out.rrd",
        "trace_trunc.npz",
        absent=("{tmp}/out.rrd",),
    ),
    Case("view-limit-0", "view {trace} -o {tmp}/out.rrd --limit 0", "--limit", absent=("{tmp}/out.rrd",)),
    Case("export-dataset-missing", "export lerobot {tmp}/nods -o {tmp}/out", "nods"),
    Case("export-fps-0", "export lerobot {data} -o {tmp}/out --fps 0", "--fps"),
    Case(
        "export-out-inside-dataset",
        "export lerobot {data} -o {data}/lerobot",
        "inside the input",
        absent=("{data}/lerobot",),
    ),
    Case("serve-checkpoint-missing", "serve --checkpoint {tmp}/nockpt --port 0", "nockpt"),
    Case("demo-workers-0", "demo --out {tmp}/out --workers 0", "--workers"),
    Case("demo-preset-unknown", "demo --out {tmp}/out --config nope", "nope"),
    # ---------------------------------------------------------------- bench
    Case("bench-experiment-unknown", "bench tables --out {tmp}/out", "'tables'"),
    Case("bench-budget-unknown", "bench paper --config nope --out {tmp}/out", "nope"),
    Case("bench-rollouts-0", "bench paper --config smoke --rollouts 0 --out {tmp}/out", "rollouts"),
    Case("bench-workers-0", "bench paper --workers 0 --out {tmp}/out", "--workers"),
    Case("bench-task-unknown", "bench warmup --tasks sorting --out {tmp}/out", "bench.tasks"),
    Case("bench-field-unknown", "bench paper --set nope=1 --out {tmp}/out", "nope"),
    Case("bench-field-nan", "bench paper --set rollouts=nan --out {tmp}/out", "rollouts"),
    Case(
        "bench-warmup-override-unknown",
        "bench warmup --config smoke --set 'warmup_overrides=[\"optim.lrr=1\"]' --out {tmp}/out",
        "lrr",
    ),
    Case(
        "bench-eval-seeds-outside-split",
        "bench paper --set eval_seed=998 --rollouts 5 --out {tmp}/out",
        "evaluation seeds 998..1002",
    ),
    Case("bench-out-is-file", "bench paper --out {txt}", "exists and is not a folder", absent=()),
    Case(
        "bench-out-not-empty", "bench paper --out {data}", "already exists", absent=(), unchanged=("{data}",)
    ),
]


def _argv(case: Case, files: dict[str, str], tmp: Path) -> list[str]:
    import shlex

    return [part.format(**files, tmp=tmp) for part in shlex.split(case.argv)]


def _listing(path: str) -> list[tuple[str, int]]:
    root = Path(path)
    return sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*"))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_naming_it_and_leaves_nothing(case, f, tmp_path, capsys):
    tmp = tmp_path / "case"
    tmp.mkdir()
    unchanged = {p: _listing(p.format(**f, tmp=tmp)) for p in case.unchanged}
    code = cli.main(_argv(case, f, tmp))
    out, err = capsys.readouterr()
    shown = [line.rsplit("\r", 1)[-1] for line in err.splitlines()]  # what a terminal shows (progress bars)
    lines = [line for line in shown if line.strip() and not line.startswith("warning:")]
    assert code == case.code, err
    assert "Traceback" not in out + err
    assert len(lines) == 1, err
    verb = case.argv.split()[0]
    assert lines[0].startswith(f"tracegen {verb}: error: "), lines[0]
    assert case.needle.format(**f, tmp=tmp) in lines[0], lines[0]
    for path in case.absent:
        assert not Path(path.format(**f, tmp=tmp)).exists(), f"partial output {path}"
    for path, before in unchanged.items():
        assert _listing(path.format(**f, tmp=tmp)) == before, f"{path} changed"
    assert sorted(os.listdir(tmp)) == [], f"left behind: {os.listdir(tmp)}"


def test_corpus_has_at_least_80_cases_across_every_verb():
    verbs = {c.argv.split()[0] for c in CASES}
    assert len(CASES) >= 80
    assert verbs >= {
        "forge",
        "train",
        "warmup",
        "predict",
        "execute",
        "sim",
        "view",
        "export",
        "serve",
        "demo",
        "bench",
    }


# ------------------------------------------------------------------------------------ the error policy


def _verb_raising(monkeypatch, err: BaseException) -> None:
    class Broken:
        @staticmethod
        def configure(parser):
            parser.add_argument("--x")

        @staticmethod
        def run(args):
            raise err

    monkeypatch.setattr(cli, "_command_module", lambda verb: Broken if verb == "predict" else None)


def test_unexpected_error_is_one_line_that_points_to_debug(monkeypatch, capsys):
    _verb_raising(monkeypatch, RuntimeError("boom\nsecond line"))
    assert cli.main(["predict"]) == cli.EXIT_INTERNAL
    err = capsys.readouterr().err
    assert err == (
        "tracegen predict: unexpected error: RuntimeError: boom (rerun with --debug for the traceback)\n"
    )


def test_debug_shows_the_traceback(monkeypatch):
    _verb_raising(monkeypatch, RuntimeError("boom"))
    with pytest.raises(RuntimeError, match="boom"):
        cli.main(["predict", "--debug"])


def test_os_errors_with_a_file_name_are_expected_errors(monkeypatch, capsys):
    _verb_raising(monkeypatch, OSError(28, "No space left on device", "/data/out/shard.parquet"))
    assert cli.main(["predict"]) == 1
    assert capsys.readouterr().err == (
        "tracegen predict: error: /data/out/shard.parquet: No space left on device\n"
    )


def test_cli_is_offline_unless_online(monkeypatch):
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.delenv("TRANSFORMERS_OFFLINE", raising=False)
    cli.main([])
    assert os.environ["HF_HUB_OFFLINE"] == "1" and os.environ["TRANSFORMERS_OFFLINE"] == "1"
    cli.main(["--online"])
    assert os.environ["HF_HUB_OFFLINE"] == "0"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_output_parent_is_one_line(f, capsys):
    Path(f["readonly"]).chmod(0o555)
    try:
        assert cli.main(["forge", f["rgbd"], "-o", f"{f['readonly']}/out", "--quiet"]) == 1
    finally:
        Path(f["readonly"]).chmod(0o755)
    assert "is not writable" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ files and workers


def test_atomic_writes_are_readable_by_others(tmp_path):
    from tracegen.io import atomic_write_text, make_temp_dir

    atomic_write_text(tmp_path / "a.json", "{}")
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert make_temp_dir(tmp_path / "b").stat().st_mode & 0o777 == 0o755


def test_worker_counts_are_capped_at_the_cores_and_tasks(capsys):
    from tracegen.rundir import cap_workers

    assert cap_workers(1000, tasks=2) == 2
    assert "capped at 2" in capsys.readouterr().err
    assert cap_workers(1000) == len(os.sched_getaffinity(0))
    with pytest.raises(InputError, match="--workers"):
        cap_workers(0)


def test_cotracker_without_local_repo_never_fetches_remote_code(monkeypatch):
    import torch

    from tracegen.errors import BackendUnavailableError
    from tracegen.forge.config import TrackingConfig
    from tracegen.forge.tracking import cotracker

    def no_hub(*args, **kwargs):
        raise AssertionError("torch.hub.load called")

    monkeypatch.setattr(torch.hub, "load", no_hub)
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None)
    with pytest.raises(BackendUnavailableError, match="no local repo"):
        cotracker.load_cotracker(TrackingConfig(backend="cotracker3"))


# ------------------------------------------------------------------------------------ per episode, resume


def _forge(src: str, out: Path, *extra: str) -> int:
    return cli.main(["forge", src, "-o", str(out), "--config", "tiny", "--quiet", *extra])


def test_damaged_episodes_fail_alone_and_a_damaged_shard_is_redone(tmp_path, capsys):
    """A truncated cameras.npz and a negative fps in meta.json fail their own episodes only; a resumed
    run over a truncated shard redoes its episodes instead of reporting them done."""
    from tracegen.forge.synthetic import make_scene, write_rgbd_episode
    from tracegen.forge.writer import read_card

    src = tmp_path / "src"
    for name in ("good", "cams", "fps"):
        write_rgbd_episode(make_scene(num_frames=8, size=(32, 24), seed=1), src / name)
    cams = src / "cams" / "cameras.npz"
    cams.write_bytes(cams.read_bytes()[:100])
    meta = json.loads((src / "fps" / "meta.json").read_text())
    (src / "fps" / "meta.json").write_text(json.dumps({**meta, "fps": -10}))
    out = tmp_path / "forged"
    assert _forge(str(src), out) == 0
    text = capsys.readouterr().out
    assert "Traceback" not in text
    assert f"failed src.cams: {cams}: cannot read cameras" in text
    assert "failed src.fps: episode src.fps: fps must be a positive number, got -10" in text
    card = read_card(out)
    assert [e for s in card["shards"] for e in s["episodes"]] == ["src.good"]
    rows_before = card["counts"]["samples"]
    shard = out / card["shards"][0]["file"]
    shard.write_bytes(shard.read_bytes()[:-50])
    assert _forge(str(src), out) == 1  # an existing dataset needs --resume
    assert "pass --resume" in capsys.readouterr().err
    assert _forge(str(src), out, "--resume") == 0
    text = capsys.readouterr().out
    assert "damaged shard shards/part-00000.parquet" in text and "1 episode(s) written" in text
    card = read_card(out)
    assert card["counts"]["samples"] == rows_before and card["counts"]["episodes"] == 1
    assert [e for s in card["shards"] for e in s["episodes"]] == ["src.good"]
    assert {f["episode"] for f in card["failed"]} == {"src.cams", "src.fps"}


def test_overwrite_replaces_the_old_run(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.txt").write_text("old run")
    from tracegen.rundir import prepare_output

    assert prepare_output(out, overwrite=True) == "overwrite"
    assert list(out.iterdir()) == []


# ------------------------------------------------------------------------------------ fuzzing the readers

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.binary(max_size=300))
def test_fuzzed_json_files_give_one_input_error(tmp_path, data):
    from tracegen.control.inputs import read_intrinsics, read_transform

    path = tmp_path / "fuzz.json"
    path.write_bytes(data)
    for reader in (read_intrinsics, read_transform):
        try:
            reader(path)
        except InputError as err:
            assert "\n" not in str(err) and str(path) in str(err)


@FUZZ
@given(data=st.binary(max_size=400), keep=st.integers(0, 2000))
def test_fuzzed_npz_files_give_one_input_error(tmp_path, data, keep):
    from tracegen.io import open_npz
    from tracegen.trace import Trace

    good = io.BytesIO()
    np.savez_compressed(good, uvz=np.zeros((4, 2, 3)), meta_json=np.array("{}"))
    for blob in (data, good.getvalue()[:keep], good.getvalue()[:keep] + data):
        path = tmp_path / "fuzz.npz"
        path.write_bytes(blob)
        with pytest.raises(TracegenError) as info:
            Trace.load(path)
        assert "\n" not in str(info.value)
        try:
            with open_npz(path) as npz:
                for name in npz.files:
                    npz[name]
        except InputError as err:
            assert str(path) in str(err)


@FUZZ
@given(data=st.binary(max_size=300), keep=st.integers(0, 400))
def test_fuzzed_png_files_give_one_input_error(tmp_path, data, keep):
    from tracegen.control.inputs import read_depth, read_rgb

    buf = io.BytesIO()
    from PIL import Image

    Image.fromarray(np.full((6, 8), 700, np.uint16)).save(buf, format="PNG")
    for blob in (data, buf.getvalue()[:keep], buf.getvalue()[:keep] + data):
        path = tmp_path / "fuzz.png"
        path.write_bytes(blob)
        for read in (read_rgb, lambda p: read_depth(p, "mm")):
            try:
                read(path)
            except InputError as err:
                assert "\n" not in str(err) and str(path) in str(err)


def test_train_resume_continues_the_same_run_and_refuses_other_settings(tmp_path, capsys):
    """Through the CLI: a finished run is refused without --resume, resumes with the same settings, and
    names the setting that differs (optim.lr) instead of silently continuing it."""
    from tracegen.trace import TraceSpec
    from tracegen.train.synthetic import SyntheticConfig, make_dataset

    data = make_dataset(
        tmp_path / "data", 3, TraceSpec(), SyntheticConfig(image_size=48, block_size=12), seed=0
    )
    run = tmp_path / "run"
    quick = ["--batch-size", "2", "--no-progress", "--val-fraction", "0", "--set", "save_every=1"]
    base = ["train", "--data", str(data), "--out", str(run), *quick]
    assert cli.main([*base, "--steps", "1"]) == 0
    assert cli.main([*base, "--steps", "2"]) == 1
    assert "pass --resume" in capsys.readouterr().err
    assert cli.main([*base, "--steps", "2", "--resume", "--lr", "5e-3"]) == 1
    assert "optim.lr: 0.001 -> 0.005" in capsys.readouterr().err
    assert cli.main([*base, "--steps", "2", "--resume"]) == 0
    assert "trained 2 steps" in capsys.readouterr().err
