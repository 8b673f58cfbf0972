"""Occlusion-aware LK against synthetic scenes with exact tracks and visibility (tracegen.forge.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from tracegen.forge.config import OcclusionConfig, TrackingConfig
from tracegen.forge.synthetic import make_scene
from tracegen.forge.tracking.lk import (
    LKTracker,
    appearance_ok,
    flat_neighbours,
    flat_prediction,
    sample_patches,
)
from tracegen.trace import query_grid

FRAMES = 16
SIZE = (96, 72)


@pytest.fixture(scope="module")
def pass_over():
    """A fixed camera; a textured card slides across the textured wall, covering and uncovering it."""
    scene = make_scene(num_frames=FRAMES, size=SIZE, camera="fixed", object_shift_m=(0.9, 0.0, 0.0), seed=2)
    frames = np.stack([scene.render(t)[0] for t in range(FRAMES)])
    queries = query_grid(*SIZE, 12)
    truth, visible = scene.ground_truth(0, queries, FRAMES)
    return frames, queries, truth, visible


def tracker(**occlusion) -> LKTracker:
    return LKTracker(TrackingConfig(occlusion=OcclusionConfig(**occlusion)))


def test_points_covered_by_a_moving_object_are_invisible_not_dragged(pass_over):
    frames, queries, truth, visible = pass_over

    def stats(result):
        err = np.linalg.norm(result.uv - truth[..., :2], axis=-1)[result.visible & visible]
        return (result.visible & ~visible).sum() / result.visible.sum(), np.percentile(err, 95)

    old_false, old_p95 = stats(tracker(enabled=False).track(frames, queries))
    new_false, new_p95 = stats(tracker().track(frames, queries))
    assert new_false < 0.015 and new_false <= old_false + 0.002  # re-acquisition adds no false hits
    assert new_p95 < 1.1 * old_p95
    # the appearance check of visible points (off by default, see OcclusionConfig) cuts sliding
    checked_false, checked_p95 = stats(tracker(chain_appearance_check=True).track(frames, queries))
    assert checked_false < old_false and checked_p95 < 0.6 * old_p95


def test_points_are_reacquired_after_the_occluder_has_passed(pass_over):
    frames, queries, _, visible = pass_over
    reappearing = (~visible[:, 1:-1]).any(axis=1) & visible[:, -1] & visible[:, 0]
    assert reappearing.sum() >= 8
    new = tracker().track(frames, queries)
    old = tracker(enabled=False).track(frames, queries)
    assert new.visible[reappearing, -1].mean() >= 0.4
    assert not old.visible[reappearing, -1].any()  # the chained tracker loses them for good
    # ... and over the whole window the new tracker sees at least as much of what is visible
    recall = lambda r: (r.visible & visible).sum() / visible.sum()  # noqa: E731
    assert recall(new) >= recall(old) > 0.5


def test_flat_points_of_a_still_scene_stay_visible_and_still():
    rng = np.random.default_rng(0)
    frame = np.full((48, 64, 3), 120, np.uint8)
    frame[10:30, 10:30] = rng.integers(0, 255, (20, 20, 3), dtype=np.uint8)  # one textured patch
    frames = np.repeat(frame[None], 6, axis=0)
    # one flat point and textured ones (from which the tracker sees that the camera is still)
    queries = np.array([[50.0, 30.0], [15.0, 15.0], [25.0, 15.0], [15.0, 25.0], [25.0, 25.0]])
    result = tracker().track(frames, queries)
    assert result.visible.all()
    assert np.abs(result.uv - queries[:, None]).max() < 0.05


def test_a_flat_point_under_a_moving_camera_is_not_kept():
    import cv2

    from tracegen.forge.synthetic import texture

    tex = texture(160, seed=4)
    tex[60:100, 60:100] = 128  # a flat square
    frames = []
    for k in range(6):
        M = np.array([[1.0, 0, -30 - 2.0 * k], [0, 1.0, -30.0]])
        frames.append(cv2.warpAffine(tex, M, (96, 96)))
    result = tracker().track(np.stack(frames), np.array([[50.0, 50.0]]))  # centre of the flat square
    assert not result.visible[0, 2:].any()


def test_appearance_check_refuses_a_different_patch_and_accepts_the_same():
    rng = np.random.default_rng(1)
    gray = rng.integers(0, 255, (40, 40)).astype(np.uint8)
    other = rng.integers(0, 255, (40, 40)).astype(np.uint8)
    uv = np.array([[20.0, 20.0]])
    template = sample_patches(gray, uv, 9)
    cfg = OcclusionConfig()
    assert appearance_ok(template, sample_patches(gray, uv, 9), cfg).all()
    assert not appearance_ok(template, sample_patches(other, uv, 9), cfg).any()
    # a uniform occluder in front of a textured point fails too
    assert not appearance_ok(template, np.full_like(template, 90.0), cfg).any()


def test_dense_flow_is_computed_once_per_frame_pair_across_overlapping_windows(pass_over):
    frames, queries, _, _ = pass_over
    lk = tracker()
    lk.track(frames[:10], queries)
    calls = []
    original = lk._dis.calc
    lk._dis = type("Counting", (), {"calc": lambda self, a, b, f: calls.append(1) or original(a, b, f)})()
    lk.track(frames[4:12], queries)  # pairs 4-5 ... 8-9 are cached, 9-10 and 10-11 are new
    assert len(calls) == 2 * 2


def test_a_small_flat_patch_moves_with_its_textured_neighbours():
    import cv2

    from tracegen.forge.synthetic import texture

    tex = texture(160, seed=5)
    tex[74:86, 74:86] = 128  # a 12-pixel flat square at (80, 80)
    frames, shift = [], np.array([1.25, -0.5])
    for k in range(6):
        M = np.array([[1.0, 0, -30 + shift[0] * k], [0, 1.0, -30 + shift[1] * k]])
        frames.append(cv2.warpAffine(tex, M, (96, 96)))
    ring = np.array([[50.0 + dx, 50.0 + dy] for dx in (-10, 0, 10) for dy in (-10, 0, 10) if dx or dy])
    queries = np.concatenate([[[50.0, 50.0]], ring])  # the flat centre first
    result = tracker().track(np.stack(frames), queries)
    expected = queries[0] + np.arange(6)[:, None] * shift
    assert result.visible[0].all()
    assert np.abs(result.uv[0] - expected).max() < 0.3


def noisy_still_scene_with_a_sliding_card(frames: int = 12, step_px: float = 0.4):
    """A weakly textured wall under sensor noise (grey std 3) and a textured card sliding by step_px
    per frame; returns frames (T, H, W, 3), queries (M, 2), whether each query is on the card (M,)
    and the card's true shift per frame (T, 2)."""
    import cv2

    from tracegen.forge.synthetic import texture

    rng = np.random.default_rng(7)
    wall = (0.25 * texture(96, seed=8).astype(np.float32) + 96).astype(np.float32)  # weak texture
    card = texture(32, seed=9).astype(np.float32)
    out, shifts = [], []
    for t in range(frames):
        shift = np.array([step_px * t, 0.0])
        layer = np.zeros_like(wall)
        mask = np.zeros(wall.shape[:2], np.float32)
        M = np.array([[1.0, 0.0, 20.0 + shift[0]], [0.0, 1.0, 30.0]])
        layer = cv2.warpAffine(card, M, (96, 96), dst=layer, borderMode=cv2.BORDER_TRANSPARENT)
        mask = cv2.warpAffine(np.ones((32, 32), np.float32), M, (96, 96))[..., None]
        image = wall * (1 - mask) + layer * mask + rng.normal(0, 3, wall.shape)
        out.append(np.clip(image, 0, 255).astype(np.uint8))
        shifts.append(shift)
    queries = query_grid(96, 96, 12)
    on_card = (queries[:, 0] > 26) & (queries[:, 0] < 46) & (queries[:, 1] > 36) & (queries[:, 1] < 56)
    return np.stack(out), queries, on_card, np.array(shifts)


def test_still_points_are_held_at_their_query_pixel_and_moving_ones_still_move():
    frames, queries, on_card, shifts = noisy_still_scene_with_a_sliding_card()
    far = np.array(
        [not on_card[i] and np.abs(queries[i] - [36.0, 46.0]).max() > 30 for i in range(len(queries))]
    )

    def drift_and_card_error(result):
        drift = np.linalg.norm(result.uv[far] - queries[far, None], axis=-1).max(axis=1)
        card = np.linalg.norm(result.uv[on_card] - (queries[on_card, None] + shifts[None]), axis=-1)
        return float(np.median(drift)), float(np.median(card[:, -1]))

    held_drift, held_card = drift_and_card_error(tracker().track(frames, queries))
    free_drift, free_card = drift_and_card_error(tracker(still_hold=False).track(frames, queries))
    assert free_drift > 0.1  # chained LK wanders on the noisy, weakly textured wall ...
    assert held_drift < 0.02  # ... held points do not
    assert held_card < 0.5 and held_card <= free_card + 0.1  # the sliding card is not frozen
    assert on_card.sum() >= 4 and far.sum() >= 20


def test_a_slowly_panning_camera_holds_no_point():
    """Every pixel moves a little each frame: no point may be left behind at its query pixel."""
    import cv2

    from tracegen.forge.synthetic import texture

    rng = np.random.default_rng(3)
    tex = texture(160, seed=6).astype(np.float32)
    shift = np.array([0.35, 0.2])
    frames = []
    for k in range(10):
        M = np.array([[1.0, 0, -30 + shift[0] * k], [0, 1.0, -30 + shift[1] * k]])
        image = cv2.warpAffine(tex, M, (96, 96)) + rng.normal(0, 1.0, (96, 96, 3))
        frames.append(np.clip(image, 0, 255).astype(np.uint8))
    queries = query_grid(96, 96, 8)[query_grid(96, 96, 8).min(axis=1) > 8]
    result = tracker().track(np.stack(frames), queries)
    end = queries + 9 * shift
    err = np.linalg.norm(result.uv[:, -1] - end, axis=1)[result.visible[:, -1]]
    assert result.visible[:, -1].mean() > 0.6
    assert np.median(err) < 0.3  # nobody stayed behind at the query pixel (3.6 px away)


def test_no_point_is_held_while_the_camera_moves():
    """A gentle grey ramp (like a shaded surface) under sensor noise changes by less than the noise at
    its query pixels while the camera pans 3.5 px; the textured points show that the camera moves, so
    nothing may be held there (hold_max_camera_px)."""
    import cv2

    from tracegen.forge.synthetic import texture

    rng = np.random.default_rng(5)
    scene = texture(160, seed=12).astype(np.float32)
    scene[:, :80] = (40 + 0.7 * np.arange(80, dtype=np.float32))[None, :, None]
    frames = []
    for k in range(8):
        M = np.array([[1.0, 0, -30 + 0.5 * k], [0, 1.0, -30.0]])
        image = cv2.warpAffine(scene, M, (96, 96)) + rng.normal(0, 2.0, (96, 96, 3))
        frames.append(np.clip(image, 0, 255).astype(np.uint8))
    queries = query_grid(96, 96, 10)
    ramp = (queries[:, 0] > 6) & (queries[:, 0] < 40) & (queries[:, 1] > 6) & (queries[:, 1] < 90)

    def held_share(result):
        return (np.abs(result.uv[ramp, -1] - queries[ramp]).max(axis=1) < 1e-9).mean()

    assert held_share(tracker(hold_max_camera_px=1e3).track(np.stack(frames), queries)) > 0.9
    result = tracker().track(np.stack(frames), queries)
    assert held_share(result) < 0.05
    end_x = result.uv[ramp, -1, 0][result.visible[ramp, -1]]
    assert np.median(np.abs(end_x - (queries[ramp, 0][result.visible[ramp, -1]] + 3.5))) < 0.5


def ring_around_a_flat_point(ring_shift, flat_shift=(0.0, 0.0)):
    """One flat point at (48, 48) of a 96x96 frame, a ring of 8 textured neighbours 10 px away whose
    accepted positions moved by ring_shift, and 12 textured points far away that stay (a still camera);
    returns flat_prediction's inputs but the config: the flat point's dense-flow prediction moved by
    flat_shift."""
    ring = [[48.0 + dx, 48.0 + dy] for dx in (-10, 0, 10) for dy in (-10, 0, 10) if dx or dy]
    far = [[x, y] for x in (5.0, 90.0) for y in (5.0, 25.0, 70.0, 90.0)]
    far += [[25.0, 5.0], [70.0, 5.0], [25.0, 90.0], [70.0, 90.0]]
    queries = np.array([[48.0, 48.0], *ring, *far])
    flat = np.zeros(len(queries), bool)
    flat[0] = True
    cand = queries.copy()
    cand[1:9] += ring_shift
    pred = cand.copy()
    pred[0] += flat_shift
    ok = np.ones(len(queries), bool)
    return queries, cand, ok, flat, pred


@pytest.mark.parametrize("follow_min_px, expected", [(1.0, (0.0, 0.0)), (0.0, (0.5, 0.2))])
def test_a_still_flat_point_does_not_copy_its_neighbours_sub_pixel_slide(follow_min_px, expected):
    """The white table of the coffee pour: flat points sit at their query pixel, but in the frames where
    their weakly textured neighbours agree on a small LK slide they copied it, and the largest
    displacement (the still drift) is that slide. Below flat_follow_min_px a still flat point stays
    (0 gives the previous behaviour)."""
    queries, cand, ok, flat, pred = ring_around_a_flat_point(ring_shift=(0.5, 0.2))
    cfg = OcclusionConfig(flat_follow_min_px=follow_min_px)
    neighbours, near = flat_neighbours(queries, flat, ~flat, (96, 96), cfg)
    out, visible = flat_prediction(
        queries, cand, ok, np.nonzero(flat)[0], np.nonzero(~flat)[0], neighbours, near, pred, cfg
    )
    assert visible[0]
    assert np.allclose(out[0], queries[0] + expected, atol=1e-9)


def test_a_flat_point_still_follows_neighbours_that_clearly_move():
    queries, cand, ok, flat, pred = ring_around_a_flat_point(ring_shift=(1.2, 0.0), flat_shift=(1.2, 0.0))
    cfg = OcclusionConfig()
    neighbours, near = flat_neighbours(queries, flat, ~flat, (96, 96), cfg)
    out, visible = flat_prediction(
        queries, cand, ok, np.nonzero(flat)[0], np.nonzero(~flat)[0], neighbours, near, pred, cfg
    )
    assert visible[0]
    assert np.allclose(out[0], queries[0] + [1.2, 0.0], atol=1e-9)
