"""tracegen.serve.schema: every malformed or oversized request field gives one line naming the field
and the right HTTP status; good requests come out in metres."""

import io

import numpy as np
import pytest

from tracegen.serve.config import Limits
from tracegen.serve.schema import parse_plan, parse_predict
from tracegen.serve.wire import WireError, encode_array

LIMITS = Limits(max_image_pixels=64 * 64)


def body(**changes):
    rng = np.random.default_rng(0)
    out = {
        "rgb": encode_array(rng.integers(0, 256, (20, 24, 3), dtype=np.uint8), True),
        "depth": encode_array(np.full((20, 24), 800, np.uint16), True),
        "depth_unit": "mm",
        "K": [[30.0, 0, 12], [0, 30.0, 10], [0, 0, 1]],
        "instruction": "  pick up the block ",
    }
    out.update(changes)
    return {k: v for k, v in out.items() if v is not None}


def rejected(b, parse=parse_predict):
    with pytest.raises(WireError) as info:
        parse(b, LIMITS)
    assert "\n" not in str(info.value)
    return info.value


def test_a_good_request_is_converted_to_metres_and_defaults():
    req = parse_predict(body(), LIMITS)
    assert req.depth.dtype == np.float32 and np.allclose(req.depth, 0.8)
    assert req.instruction == "pick up the block" and req.samples == 1 and req.seed == 0
    assert req.steps is None and req.sampler is None and req.guidance is None


@pytest.mark.parametrize(
    ("changes", "field", "status"),
    [
        ({"rgb": None}, "rgb", 422),
        ({"instruction": None}, "instruction", 422),
        ({"instruction": "   "}, "instruction", 422),
        ({"instruction": "x" * 1001}, "instruction", 422),
        ({"rgb": encode_array(np.zeros((20, 24, 3), np.float32), True)}, "rgb", 422),  # wrong dtype
        ({"rgb": encode_array(np.zeros((20, 24), np.uint8), True)}, "rgb", 422),  # wrong shape
        ({"rgb": encode_array(np.zeros((4, 24, 3), np.uint8), True)}, "rgb", 422),  # too small
        ({"rgb": {"dtype": "uint8", "shape": [100, 100, 3], "data": b""}}, "rgb", 413),  # too many pixels
        ({"depth": encode_array(np.zeros((20, 23), np.float32), True)}, "depth", 422),
        ({"depth": encode_array(np.full((20, 24), np.nan, np.float32), True)}, "depth", 422),
        ({"depth": encode_array(np.full((20, 24), np.inf, np.float32), True)}, "depth", 422),
        ({"depth": encode_array(-np.ones((20, 24), np.float32), True)}, "depth", 422),
        ({"depth_unit": None}, "depth_unit", 422),
        ({"depth_unit": "furlong"}, "depth_unit", 422),
        ({"K": None}, "K", 422),
        ({"K": [[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]}, "K", 422),
        ({"K": [[1, 0], [0, 1]]}, "K", 422),
        ({"samples": 0}, "samples", 422),
        ({"samples": 17}, "samples", 422),
        ({"samples": 1.5}, "samples", 422),
        ({"steps": True}, "steps", 422),
        ({"sampler": "rk4"}, "sampler", 422),
        ({"guidance": float("nan")}, "guidance", 422),
        ({"seed": -1}, "seed", 422),
        ({"colour": "red"}, "colour", 422),  # unknown field: a typo is not silently ignored
    ],
)
def test_bad_fields_are_named_with_their_status(changes, field, status):
    err = rejected(body(**changes))
    assert str(err).startswith(field) and err.status == status


def test_partly_missing_depth_is_accepted_as_no_measurement():
    d = np.full((20, 24), 0.9, np.float32)
    d[:5] = np.nan
    d[5:8] = 0
    req = parse_predict(body(depth=encode_array(d, True), depth_unit="m"), LIMITS)
    assert (req.depth[:8] == 0).all() and np.allclose(req.depth[8:], 0.9)


def test_image_files_are_decoded_and_checked_by_header_size():
    from PIL import Image

    def png(a):
        buf = io.BytesIO()
        Image.fromarray(a).save(buf, format="PNG")
        return {"file": buf.getvalue()}

    rgb = np.random.default_rng(3).integers(0, 256, (20, 24, 3), dtype=np.uint8)
    depth_mm = np.full((20, 24), 750, np.uint16)
    req = parse_predict(body(rgb=png(rgb), depth=png(depth_mm)), LIMITS)
    assert np.array_equal(req.rgb, rgb) and np.allclose(req.depth, 0.75)
    assert rejected(body(rgb=png(np.zeros((80, 80, 3), np.uint8)))).status == 413
    assert "not a readable image" in str(rejected(body(rgb={"file": b"GIF89 nope"})))


def test_plan_needs_a_pose_a_3d_prediction_and_only_preset_names():
    pose = np.eye(4).tolist()
    assert str(rejected(body(), parse_plan)).startswith("T_base_cam")
    assert str(rejected(body(T_base_cam=pose, depth=None, depth_unit=None, K=None), parse_plan)).startswith(
        "depth"
    )
    bad = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]  # a reflection, not a rotation
    assert "proper rotation" in str(rejected(body(T_base_cam=bad), parse_plan))
    assert str(rejected(body(T_base_cam=pose, control="/etc/passwd"), parse_plan)).startswith("control")
    assert str(rejected(body(T_base_cam=pose, opening=2.0), parse_plan)).startswith("opening")
    assert str(rejected(body(T_base_cam=pose, q=[0.0, np.inf]), parse_plan)).startswith("q")
    req = parse_plan(body(T_base_cam=pose, q=[0.1] * 7, opening=0.0), LIMITS)
    assert req.q.shape == (7,) and req.opening == 0.0 and req.control == "default"
