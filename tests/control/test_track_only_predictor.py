"""ModelPredictor(track_only=True): the end-effector's track without the decoder, and the same plan as the
full prediction's medoid trace for the same observation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tracegen import geometry  # noqa: E402
from tracegen.errors import ConfigError  # noqa: E402

from .conftest import HEIGHT, WIDTH, camera_setup  # noqa: E402

SMALL = [
    "rgb_primary.image_size=32",
    "rgb_primary.conv_channels=[8,16,32]",
    "depth.image_size=32",
    "depth.conv_channels=[8,16,16]",
    "text.max_length=8",
    "fusion.width=64",
    "decoder.num_layers=1",
    "decoder.num_heads=2",
    "decoder.head_dim=32",
    "decoder.time_embed_dim=64",
    "decoder.steps_per_frame=4",
    "trace.grid_size=10",
    "autocast_bf16=false",
]
"""The ``tiny`` preset (goal net, end-effector head with heights and via place) shrunk for tests."""


@pytest.fixture(scope="module")
def text_dir(tiny_bert_dir):
    return tiny_bert_dir


def _model(text_dir, *extra: str):
    from tracegen.model import TraceGen, load_config

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        return TraceGen(load_config("tiny", [*SMALL, f"text.source={text_dir}", *extra])).eval()
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def ee_model(text_dir):
    m = _model(text_dir)
    assert m.ee_head is not None and m.config.fusion.ee_height
    return m


def _observation():
    """The table (z = 0 in the base frame) seen by the control tests' camera: a random image, the table's
    depth, K, T_base_cam, and the FR3 at home with the gripper open."""
    from tracegen.robots.fr3 import FR3_HOME_Q

    K, T_base_cam = camera_setup()
    v, u = np.meshgrid(np.arange(HEIGHT) + 0.5, np.arange(WIDTH) + 0.5, indexing="ij")
    rays = geometry.unproject(np.c_[u.ravel(), v.ravel()], np.ones(u.size), K)  # z = 1 in the camera
    dirs = rays @ T_base_cam[:3, :3].T
    depth = (-T_base_cam[2, 3] / dirs[:, 2]).reshape(HEIGHT, WIDTH).astype(np.float32)
    rgb = np.random.default_rng(0).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    return SimpleNamespace(
        rgb=rgb,
        depth=depth,
        K=K,
        instruction="put the block on the plate",
        T_base_cam=T_base_cam,
        q=np.asarray(FR3_HOME_Q, float),
        opening=1.0,
    )


def test_track_only_predictor_gives_the_default_predictors_track_without_the_decoder(ee_model):
    from tracegen.control.policy import ModelPredictor

    obs = _observation()
    full = ModelPredictor(ee_model, num_samples=3, steps=2, sampler="euler").predict(obs)
    calls = []
    decoder_forward = ee_model.decoder.forward

    def counted(*args, **kwargs):
        calls.append(1)
        return decoder_forward(*args, **kwargs)

    ee_model.decoder.forward = counted
    try:
        alone = ModelPredictor(ee_model, track_only=True).predict(obs)
        assert calls == []  # the decoder never ran
        ModelPredictor(ee_model, num_samples=1, steps=1, sampler="euler").predict(obs)
        assert calls  # the counter is live: a full prediction runs it
    finally:
        del ee_model.decoder.forward
    assert alone.meta.extra["trace"] == "not sampled" and "trace" not in full.meta.extra
    ee = np.asarray(alone.meta.extra["ee_uvz"])
    assert ee.shape == (ee_model.config.trace.num_steps, 3) and not np.allclose(ee[0], ee[-1])
    np.testing.assert_array_equal(ee, np.asarray(full.meta.extra["ee_uvz"]))


def test_the_plan_from_a_track_only_prediction_is_the_full_predictions(ee_model):
    """What the policy does with each (depth rescaling to the sensor's depth, the end-effector path, the
    gripper timing, IK): the same joint trajectory and gripper events. The sensor reads 20 % deeper than the
    model was given, so the rescaling (which reads the grid's step 0) is not the identity."""
    pytest.importorskip("mink")
    from tracegen.control.config import ControlConfig
    from tracegen.control.plan import RobotState, plan_from_trace
    from tracegen.control.policy import ModelPredictor
    from tracegen.robots.ik import MinkIK

    obs = _observation()
    ik = MinkIK.fr3()
    plans = []
    for predictor in (
        ModelPredictor(ee_model, num_samples=3, steps=2, sampler="euler"),
        ModelPredictor(ee_model, track_only=True),
    ):
        trace = predictor.predict(obs)
        state = RobotState(obs.q, obs.opening)
        plans.append(
            plan_from_trace(trace, obs.T_base_cam, ik, state, ControlConfig(), sensor_depth=1.2 * obs.depth)
        )
    full, alone = plans
    assert alone.report["selection"] == "ee-track"  # the controller followed the track
    assert alone.report["depth_rescale"]["global_ratio"] == pytest.approx(1.2, abs=0.02)
    assert alone.report == full.report  # notes, gripper events, depth rescaling, path length, ...
    np.testing.assert_array_equal(alone.trajectory.times, full.trajectory.times)
    np.testing.assert_array_equal(alone.trajectory.q, full.trajectory.q)
    np.testing.assert_array_equal(alone.trajectory.tcp_targets, full.trajectory.tcp_targets)
    assert alone.trajectory.initial_opening == full.trajectory.initial_opening
    assert alone.report["path_length_m"] > 0.001  # the plan goes somewhere, so equality is not trivial


def test_track_only_needs_a_model_with_the_end_effector_head(text_dir):
    from tracegen.control.policy import ModelPredictor

    no_head = _model(
        text_dir, "fusion.ee_track=false", "fusion.ee_height=false", "fusion.ee_via=false",
        "fusion.ee_height_legs=false", "fusion.prior_path=step",
    )  # fmt: skip
    with pytest.raises(ConfigError, match="end-effector head"):
        ModelPredictor(no_head, track_only=True)
    assert ModelPredictor(no_head).predict(_observation()).meta.extra.get("ee_uvz") is None


def test_the_default_predictor_gives_predicts_medoid_bit_for_bit(ee_model):
    """ModelPredictor runs a TraceGen through a text-cached pipeline: the same trace as ``model.predict``."""
    from tracegen.control.policy import ModelPredictor, medoid

    obs = _observation()
    got = ModelPredictor(ee_model, num_samples=3, steps=2, sampler="euler", seed=5).predict(obs)
    ref = ee_model.predict(obs.rgb, obs.depth, obs.instruction, obs.K, 3, 2, "euler", seed=5)
    expected = ref[medoid(ref)]
    np.testing.assert_array_equal(got.uvz, expected.uvz)
    assert got.meta.extra == expected.meta.extra
