"""Static points held in 3D (tracegen.forge.static_hold) on synthetic scenes with exact ground truth:
a hand-held camera, a wall of flat grey blocks (flat points a 2D tracker cannot follow) and a card
sliding in front of it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracegen import geometry
from tracegen.forge.config import StaticHoldConfig, tiny_config, with_overrides
from tracegen.forge.forger import EpisodeForger
from tracegen.forge.lift import lift_with_depth
from tracegen.forge.sources import discover
from tracegen.forge.static_hold import hold_static_points, static_projections
from tracegen.forge.synthetic import make_scene
from tracegen.forge.tracking.base import TrackResult
from tracegen.forge.writer import row_to_sample
from tracegen.trace import TraceMeta, query_grid

FRAMES = 12
SIZE = (96, 72)
CARD_MOVED_PX = 2.0
"""Card points that moved farther than this (query camera, pixels) must not be static."""


def blocks(shape: tuple[int, int], cells: tuple[int, int], seed: int) -> np.ndarray:
    """A flat-shaded texture: (H, W, 3) uint8 of constant grey cells (flat patches and sharp edges)."""
    import cv2

    rng = np.random.default_rng(seed)
    grey = rng.integers(30, 190, (cells[1], cells[0], 1)).astype(np.uint8).repeat(3, axis=2)
    return cv2.resize(grey, shape, interpolation=cv2.INTER_NEAREST)


def build(card: str = "textured") -> dict:
    """The scene and its exact answers; card: ``textured``, ``flat`` (white) or ``camouflaged`` (the
    wall and the card the same uniform grey: only depth tells them apart)."""
    import cv2

    scene = make_scene(
        num_frames=FRAMES, size=SIZE, camera="handheld", object_shift_m=(0.3, 0.0, 0.0), seed=4
    )
    scene.planes[0].tex = blocks((256, 192), (8, 6), seed=0)
    if card == "flat":
        scene.planes[1].tex = np.full((64, 64, 3), 240, np.uint8)
    elif card == "camouflaged":
        scene.planes[0].tex = np.full((64, 64, 3), 128, np.uint8)
        scene.planes[1].tex = np.full((64, 64, 3), 128, np.uint8)
    rendered = [scene.render(t) for t in range(FRAMES)]
    rgb = np.stack([c for c, _ in rendered])
    depths = np.stack([d for _, d in rendered])
    queries = query_grid(*SIZE, 12)
    truth, visible = scene.ground_truth(0, queries, FRAMES)  # (N, T, 3) in the query camera
    on = scene._hits(0, queries)[1]  # plane hit by each query pixel: 0 wall, 1 card
    moved = np.linalg.norm(truth[..., :2] - truth[:, :1, :2], axis=-1)
    # each point's true pixel in its own frame (what an exact tracker would report)
    world = geometry.transform_points(
        scene.T_world_cam[0],
        geometry.unproject(truth[..., :2], np.nan_to_num(truth[..., 2], nan=1.0), scene.K),
    )
    cam = geometry.transform_points(geometry.invert_transform(scene.T_world_cam)[None], world)
    return {
        "scene": scene,
        "grays": np.stack([cv2.cvtColor(c, cv2.COLOR_RGB2GRAY) for c in rgb]),
        "depths": depths,
        "K": np.repeat(scene.K[None], FRAMES, axis=0),
        "queries": queries,
        "truth": truth,
        "visible": visible,
        "wall": on == 0,
        "card": on == 1,
        "moved": moved,
        "pixels": geometry.project(cam, scene.K),
    }


@pytest.fixture(scope="module")
def textured():
    return build("textured")


@pytest.fixture(scope="module")
def flat_card():
    return build("flat")


@pytest.fixture(scope="module")
def camouflaged():
    return build("camouflaged")


def lost_after_query(s: dict) -> TrackResult:
    """A tracker that loses every point after the query frame (flat points under a moving camera)."""
    n = len(s["queries"])
    return TrackResult(
        np.repeat(s["queries"][:, None], FRAMES, axis=1), np.arange(FRAMES)[None].repeat(n, 0) == 0
    )


def hold(s: dict, track: TrackResult, config: StaticHoldConfig | None = None):
    scene = s["scene"]
    return hold_static_points(
        s["grays"], track, s["depths"], s["K"], scene.T_world_cam, config or StaticHoldConfig()
    )


def test_lost_static_points_become_visible_at_their_exact_query_position(textured):
    s = textured
    held = hold(s, lost_after_query(s))
    wall_seen = s["wall"][:, None] & s["visible"]
    wall_seen[:, 0] = False
    assert wall_seen.sum() > 500
    assert (held.static & wall_seen).sum() >= 0.5 * wall_seen.sum()  # found again after the camera moved
    assert held.track.visible[held.static].all() and held.revealed.sum() == held.static.sum()
    # each held step sits at the point's true pixel in that frame ...
    err = np.linalg.norm(held.track.uv - s["pixels"], axis=-1)[held.static]
    assert err.max() < 0.05
    # ... and the lift gives it exactly its query position (u0, v0, z0)
    meta = TraceMeta(image_size=SIZE, K=s["scene"].K)
    trace = lift_with_depth(held.track, s["depths"], s["K"], s["scene"].T_world_cam, meta, static=held.static)
    pix, z = trace.to_pixels(), trace.uvz[..., 2]
    assert trace.visible[held.static].all()
    i, t = np.nonzero(held.static)
    np.testing.assert_allclose(pix[i, t], pix[i, 0], atol=1e-6)
    np.testing.assert_allclose(z[i, t], z[i, 0], atol=1e-9)
    # disabled: the tracker's result is returned as it was
    off = hold(s, lost_after_query(s), StaticHoldConfig(enabled=False))
    assert not off.static.any() and not off.track.visible[:, 1:].any()


def test_points_on_the_moving_card_are_not_frozen(textured, flat_card):
    # (a) an exact tracker follows the card: its points keep their tracked positions
    s = textured
    exact = TrackResult(s["pixels"].copy(), s["visible"].copy())
    held = hold(s, exact)
    moved_card = s["card"][:, None] & (s["moved"] > CARD_MOVED_PX)
    assert moved_card.sum() >= 30
    assert not held.static[moved_card].any()
    np.testing.assert_array_equal(held.track.uv[moved_card], exact.uv[moved_card])
    assert held.static[s["wall"]].sum() > 300  # while the wall is held
    # (b) a flat-coloured card that the tracker lost: its own patch and depth look unchanged as it
    # slides, but its edges move through the larger context patch, so it is not frozen either
    s = flat_card
    held = hold(s, lost_after_query(s))
    moved_card = s["card"][:, None] & (s["moved"] > CARD_MOVED_PX)
    assert moved_card.sum() >= 30
    assert not held.static[moved_card].any()
    assert held.static[s["wall"]].sum() > 300
    without_context = hold(s, lost_after_query(s), StaticHoldConfig(context_patch=0))
    assert without_context.static[moved_card].sum() >= 3  # (what the context test prevents)


@pytest.mark.parametrize("scene_name", ["textured", "camouflaged"])
def test_a_static_point_behind_the_moving_card_stays_invisible(scene_name, request):
    s = request.getfixturevalue(scene_name)  # camouflaged: the card looks exactly like the wall
    held = hold(s, lost_after_query(s))
    _, p, _, _ = static_projections(s["queries"], s["depths"], s["K"], s["scene"].T_world_cam)
    w, h = SIZE
    inside = (p[..., 0] > 1) & (p[..., 0] < w - 2) & (p[..., 1] > 1) & (p[..., 1] < h - 2)
    occluded = s["wall"][:, None] & ~s["visible"] & inside  # the card is in front of it
    occluded[:, 0] = False
    assert occluded.sum() >= 20
    assert not held.track.visible[occluded].any()
    # ... while the wall points it does not cover are held in those frames
    frames = occluded.any(axis=0)
    seen = s["wall"][:, None] & s["visible"] & frames[None]
    assert held.static[seen].sum() >= 0.5 * seen.sum() > 0


def test_the_forger_holds_static_points_and_records_how_many(rgbd_root):
    ref = next(r for r in discover(rgbd_root) if r.name == "handheld")
    base = with_overrides(tiny_config(), tracking={"window_frames": 16}, depth_pose={"backend": "sensor"})
    off = replace(base, depth_pose=replace(base.depth_pose, static_hold=StaticHoldConfig(enabled=False)))
    traces = {}
    for name, config in (("on", base), ("off", off)):
        result = EpisodeForger(config).forge(ref)
        assert result.error is None and result.rows
        traces[name] = [row_to_sample(row).trace for row in result.rows]
    counts = [t.meta.extra["static_hold"] for t in traces["on"]]
    assert all(set(c) == {"pairs", "revealed"} for c in counts)
    assert sum(c["pairs"] for c in counts) > 0
    assert all("static_hold" not in t.meta.extra for t in traces["off"])

    # held wall points stay exactly at their query position (the tracker alone drifts a little)
    def exactly_constant(trace) -> int:
        pix = trace.to_pixels()[:, trace.valid]
        still = np.abs(pix - pix[:, :1]).max(axis=(1, 2)) < 1e-4
        return int((still & trace.visible[:, trace.valid].all(axis=1)).sum())

    on = sum(exactly_constant(t) for t in traces["on"])
    assert on > 10 and on > sum(exactly_constant(t) for t in traces["off"])
