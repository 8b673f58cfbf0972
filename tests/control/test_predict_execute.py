"""`tracegen predict` / `tracegen execute`: outputs on good input; one clear error, no output on bad input."""

import json

import numpy as np
import pytest
from PIL import Image

from tracegen import geometry
from tracegen.cli import main
from tracegen.control.predict import load_observation, sample_disagreement, write_prediction
from tracegen.errors import InputError
from tracegen.trace import Trace, TraceMeta, query_grid

W, H = 64, 48
K = geometry.intrinsics_from_fov(W, H, 1.0)


@pytest.fixture
def inputs(tmp_path):
    rgb = tmp_path / "rgb.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)).save(rgb)
    depth_png = tmp_path / "depth.png"
    Image.fromarray(np.full((H, W), 1200, np.uint16)).save(depth_png)
    small = tmp_path / "small.npy"
    np.save(small, np.ones((H - 1, W), np.float32))
    k_json = tmp_path / "K.json"
    k_json.write_text(json.dumps({"K": K.tolist()}))
    return {"rgb": rgb, "depth": depth_png, "small": small, "K": k_json, "dir": tmp_path}


def test_inputs_are_read_in_metres(inputs):
    obs = load_observation(inputs["rgb"], "pick it", inputs["depth"], "mm", inputs["K"])
    assert obs.rgb.shape == (H, W, 3) and obs.depth.dtype == np.float32
    np.testing.assert_allclose(obs.depth, 1.2)
    np.testing.assert_allclose(obs.K, K)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--depth", "{depth}", "--depth-unit", "mm"], "missing K"),
        (["--depth", "{small}", "--depth-unit", "m", "--K", "{K}"], "differs from the image"),
        (["--depth", "{depth}", "--depth-unit", "furlong", "--K", "{K}"], "unknown depth unit 'furlong'"),
        (["--depth", "{depth}", "--K", "{K}"], "state the depth unit"),
    ],
)
def test_predict_malformed_inputs_fail_with_one_line_and_write_nothing(inputs, capsys, extra, message):
    out = inputs["dir"] / "out"
    args = ["predict", "--checkpoint", str(inputs["dir"] / "no_ckpt"), "--rgb", str(inputs["rgb"])]
    args += ["--instruction", "pick the block", "--out", str(out)]
    args += [a.format(**{k: str(v) for k, v in inputs.items()}) for a in extra]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


class _FakeModel:
    """Stands in for TraceGen.predict: a moving square, each sample shifted a little."""

    def predict(self, rgb, depth, instruction, K=None, num_samples=1, **_):
        grid = query_grid(W, H, 20)
        out = []
        for i in range(num_samples):
            uv = np.repeat(grid[:, None], 5, axis=1)
            moving = (np.abs(grid[:, 0] - W / 2) < 10) & (np.abs(grid[:, 1] - H / 2) < 10)
            uv[moving] += np.linspace(0, 15 + i, 5)[None, :, None]
            z = np.full(uv.shape[:2], 1.2)
            out.append(Trace.from_pixels(uv, z, TraceMeta(image_size=(W, H), K=K)))
        return out


def test_predict_writes_trace_pictures_and_a_disagreement_summary(inputs, monkeypatch, capsys):
    import tracegen.model

    monkeypatch.setattr(
        tracegen.model.TraceGen, "from_pretrained", classmethod(lambda cls, d, device="cpu": _FakeModel())
    )
    out = inputs["dir"] / "out"
    args = ["predict", "--checkpoint", "x", "--rgb", str(inputs["rgb"]), "--instruction", "slide it right"]
    args += [
        "--depth",
        str(inputs["depth"]),
        "--depth-unit",
        "mm",
        "--K",
        str(inputs["K"]),
        "--out",
        str(out),
    ]
    args += ["--samples", "3"]
    assert main(args) == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "trace.npz",
        "overlay.png",
        "overlay_samples.png",
        "trace3d.png",
        "summary.json",
        "samples",
    } <= names
    assert len(list((out / "samples").glob("*.npz"))) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["medoid"] == 1  # the middle sample is the consensus
    assert summary["endpoint_spread_px"] > 0.5 and summary["endpoint_spread_cm"] > 0
    trace = Trace.load(out / "trace.npz")
    assert trace.has_depth and trace.meta.K is not None
    assert "disagreement" in capsys.readouterr().out


def test_identical_samples_do_not_disagree(inputs):
    obs = load_observation(inputs["rgb"], "x")
    traces = _FakeModel().predict(obs.rgb, None, "x", K=K, num_samples=1) * 3
    assert sample_disagreement(traces)["endpoint_spread_px"] == 0.0
    summary = write_prediction(inputs["dir"] / "p", obs, traces)
    assert summary["samples"] == 3


# ----------------------------------------------------------------------------------------- execute


def _gripper_trace(tmp_path, lift: float = 0.0, far: float = 0.0):
    """A camera looking at the FR3's home TCP; grid points within 6 cm of it move +y 10 cm (and up by
    ``lift``, and ``far`` metres more along +y); the rest is a static backdrop 0.5 m behind."""
    from tracegen.robots.fr3 import FR3_HOME_Q, fr3_tcp_pose
    from tracegen.sim.camera import look_at_pose

    tcp = fr3_tcp_pose(np.array(FR3_HOME_Q))[:3, 3]
    T_base_cam = look_at_pose(tcp + np.array([0.9, 0.0, 0.3]), tcp)
    k = geometry.intrinsics_from_fov(W, H, 1.0)
    grid = query_grid(W, H, 20)
    tcp_cam = geometry.transform_points(geometry.invert_transform(T_base_cam), tcp)
    pts = geometry.unproject(grid, np.full(len(grid), tcp_cam[2]), k)
    near = np.linalg.norm(pts - tcp_cam, axis=1) < 0.06
    pts[~near, 2] += 0.5
    pts_base = geometry.transform_points(T_base_cam, pts)
    steps = 9
    tracks = np.repeat(pts_base[:, None], steps, axis=1)
    f = np.linspace(0, 1, steps)[:, None]
    tracks[near] += f * np.array([0.0, 0.1 + far, lift])
    cam = geometry.transform_points(geometry.invert_transform(T_base_cam), tracks)
    trace = Trace.from_camera_xyz(cam, TraceMeta(image_size=(W, H), K=k))
    trace.save(tmp_path / "trace.npz")
    (tmp_path / "T.json").write_text(json.dumps({"T_base_cam": T_base_cam.tolist()}))
    return trace, FR3_HOME_Q


def test_execute_writes_a_reachable_joint_trajectory_with_gripper_events(tmp_path, capsys):
    pytest.importorskip("mink")
    _, home = _gripper_trace(tmp_path)
    q0 = ",".join(str(q) for q in home)
    args = ["execute", str(tmp_path / "trace.npz"), "--T-base-cam", str(tmp_path / "T.json"), "--q0", q0]
    args += ["--opening", "0", "--out", str(tmp_path / "plan")]
    assert main(args) == 0
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["unreachable_samples"] == []
    assert [e["action"] for e in data["gripper_events"]] == ["open"]  # held object released at the end
    from tracegen.control.trajectory import RobotTrajectory
    from tracegen.robots.ik import MinkIK

    traj = RobotTrajectory.load(tmp_path / "plan.npz")
    ik = MinkIK.fr3()
    moved = ik.fk(traj.q[-1])[:3, 3] - ik.fk(traj.q[0])[:3, 3]
    assert moved[1] == pytest.approx(0.1, abs=0.01)  # followed the gripper's points
    assert "gripper" in capsys.readouterr().out


def test_execute_strict_refuses_unreachable_paths_and_writes_nothing(tmp_path, capsys):
    pytest.importorskip("mink")
    _, home = _gripper_trace(tmp_path, far=1.2)  # 1.3 m sideways: beyond reach
    q0 = ",".join(str(q) for q in home)
    args = ["execute", str(tmp_path / "trace.npz"), "--T-base-cam", str(tmp_path / "T.json"), "--q0", q0]
    assert main([*args, "--out", str(tmp_path / "plan"), "--strict"]) == 1
    assert "unreachable" in capsys.readouterr().err
    assert not (tmp_path / "plan.json").exists() and not (tmp_path / "plan.npz").exists()
    assert main([*args, "--out", str(tmp_path / "flagged")]) == 0
    assert json.loads((tmp_path / "flagged.json").read_text())["unreachable_samples"]


def test_execute_malformed_inputs_fail_clearly(tmp_path, capsys):
    trace, _ = _gripper_trace(tmp_path)
    no_k = Trace(trace.uvz, trace.valid, trace.visible, True, TraceMeta(image_size=(W, H)))
    no_k.save(tmp_path / "noK.npz")
    (tmp_path / "bad_T.json").write_text(json.dumps({"T_base_cam": [[1, 0], [0, 1]]}))
    np.save(tmp_path / "d.npy", np.ones((H, W + 1), np.float32))
    base = ["--out", str(tmp_path / "o")]
    cases = [
        ([str(tmp_path / "noK.npz"), "--T-base-cam", str(tmp_path / "T.json")], "missing K"),
        ([str(tmp_path / "trace.npz"), "--T-base-cam", str(tmp_path / "bad_T.json")], "4x4"),
        (
            [
                str(tmp_path / "trace.npz"),
                "--T-base-cam",
                str(tmp_path / "T.json"),
                "--depth",
                str(tmp_path / "d.npy"),
                "--depth-unit",
                "m",
            ],
            "differs from the image",
        ),
        (
            [
                str(tmp_path / "trace.npz"),
                "--T-base-cam",
                str(tmp_path / "T.json"),
                "--depth",
                str(tmp_path / "d.npy"),
                "--depth-unit",
                "inch",
            ],
            "unknown",
        ),
    ]
    for args, message in cases:
        assert main(["execute", *args, *base]) == 1
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o.json").exists()
    with pytest.raises(InputError, match="q0: expected 7"):
        from tracegen.control.inputs import parse_vector

        parse_vector("1,2,3", 7, "q0")


def test_execute_without_robot_state_follows_the_dominant_moving_cluster(tmp_path):
    pytest.importorskip("mink")
    from tracegen.control.execute import execute_files

    _gripper_trace(tmp_path)
    plan = execute_files(tmp_path / "trace.npz", tmp_path / "T.json", tmp_path / "plan")
    assert plan.report["selection"] == "moving-cluster"
    assert any("approach" in n for n in plan.report["notes"])
    assert plan.report["unreachable_samples"] == 0
    # The path ends 10 cm (+y) from the moving points' start: the approach reaches them, then follows.
    path = plan.ee_path.positions
    assert path[-1, 1] - path[0, 1] == pytest.approx(0.1, abs=0.01)
