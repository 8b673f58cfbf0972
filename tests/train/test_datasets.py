"""Datasets: forged and authors' readers, counted filtering, errors by name, split, mixing, augmentation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from standin import SPEC

from tracegen.errors import InputError
from tracegen.trace import query_grid_fractions
from tracegen.train.config import AugmentConfig, DataConfig
from tracegen.train.datasets import MixtureSampler, collate, open_datasets
from tracegen.train.sources import split_episodes
from tracegen.train.synthetic import SyntheticConfig, make_episode, write_forged


def _rows(n_episodes: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=1)
    return [r for e in range(n_episodes) for r in make_episode(cfg, SPEC, rng, f"e{e:03d}")]


def _data(*paths, **kw) -> DataConfig:
    return DataConfig(paths=tuple(str(p) for p in paths), image_size=32, **kw)


def test_forged_sample_round_trip(small_dataset: Path):
    """A loaded sample has the written trace, depth in metres (mm PNG / 1000), K and instructions."""
    bundle = open_datasets(_data(small_dataset, val_fraction=0.0), SPEC)
    item = bundle.train[0]
    row = pq.read_table(small_dataset / "shards" / "part-00000.parquet").slice(0, 1).to_pylist()[0]
    assert item["sample_id"] == row["sample_id"]
    uvz = np.asarray(row["uvz"], np.float32).reshape(SPEC.num_points, SPEC.num_steps, 3)
    np.testing.assert_allclose(item["uvz"].numpy(), uvz, atol=1e-6)
    assert (
        item["image"].shape == (3, 32, 32)
        and 0.0 <= float(item["image"].min()) <= float(item["image"].max()) <= 1.0
    )
    assert abs(float(item["depth"].max()) - 1.0) < 1e-6 and bool(item["has_depth"])
    np.testing.assert_allclose(item["K"].numpy().ravel(), row["K"])
    assert item["instruction"] == row["instructions"][0]
    batch = collate([bundle.train[0], bundle.train[1]])
    assert batch["uvz"].shape == (2, SPEC.num_points, SPEC.num_steps, 3) and len(batch["instruction"]) == 2


def test_filtering_is_counted(tmp_path: Path):
    """Short and static samples are rejected and counted by reason; the rest are kept."""
    rows = _rows(10)
    for r in rows[:3]:  # too few valid steps
        r["valid"] = [True, True] + [False] * (SPEC.num_steps - 2)
    for r in rows[3:5]:  # nothing moves
        uvz = np.asarray(r["uvz"], np.float32).reshape(SPEC.num_points, SPEC.num_steps, 3)
        r["uvz"] = np.repeat(uvz[:, :1], SPEC.num_steps, axis=1).ravel().tolist()
    write_forged(tmp_path / "ds", rows, SPEC)
    bundle = open_datasets(_data(tmp_path / "ds", val_fraction=0.0), SPEC)
    assert bundle.report.rows == 10 and bundle.report.kept == 5 and len(bundle.train) == 5
    assert dict(bundle.report.rejected) == {"too_few_valid_steps": 3, "no_moving_point": 2}
    assert "too_few_valid_steps=3" in bundle.summary()


def test_zero_usable_samples_is_a_clear_error(tmp_path: Path):
    rows = _rows(3)
    for r in rows:
        r["valid"] = [True] + [False] * (SPEC.num_steps - 1)
    write_forged(tmp_path / "ds", rows, SPEC)
    with pytest.raises(InputError, match=r"no usable training samples.*too_few_valid_steps=3"):
        open_datasets(_data(tmp_path / "ds"), SPEC)


def test_corrupt_shard_is_named(tmp_path: Path):
    """A damaged shard stops indexing with its path; with on_corrupt=skip it is reported and skipped."""
    root = write_forged(tmp_path / "ds", _rows(8), SPEC, rows_per_shard=4)
    bad = root / "shards" / "part-00001.parquet"
    bad.write_bytes(b"not a parquet file at all")
    with pytest.raises(InputError, match=r"part-00001\.parquet"):
        open_datasets(_data(root), SPEC)
    bundle = open_datasets(_data(root, on_corrupt="skip", val_fraction=0.0), SPEC)
    assert bundle.report.corrupt == [str(bad)] and len(bundle.train) == 4


def test_a_shard_damaged_after_its_first_rows_is_skipped_whole(tmp_path: Path):
    """Counts and samples agree: no rows of a half-read corrupt shard are kept."""
    rows = _rows(8)
    rows[6]["uvz"] = rows[6]["uvz"][:-3]  # the second shard's third row has a truncated trace
    root = write_forged(tmp_path / "ds", rows, SPEC, rows_per_shard=4)
    bundle = open_datasets(_data(root, on_corrupt="skip", val_fraction=0.0), SPEC)
    assert bundle.report.corrupt == [str(root / "shards" / "part-00001.parquet")]
    assert len(bundle.train) == 4 and bundle.report.kept == 4 and bundle.report.rows == 4


def test_wrong_card_and_grid_are_refused(tmp_path: Path):
    root = write_forged(tmp_path / "ds", _rows(2), SPEC)
    card = json.loads((root / "dataset.json").read_text())
    card["trace_spec"]["grid_size"] = 20
    (root / "dataset.json").write_text(json.dumps(card))
    with pytest.raises(InputError, match="grid_size 20 does not match"):
        open_datasets(_data(root), SPEC)
    (root / "dataset.json").write_text("{}")
    with pytest.raises(InputError, match="not a forged dataset card"):
        open_datasets(_data(root), SPEC)


def test_episode_split_is_disjoint_and_stable():
    keys = [f"src/ep{i:03d}" for i in range(200)]
    val = split_episodes(keys, 0.1, "salt")
    assert 5 < len(val) < 40
    more = split_episodes([*keys, *(f"src/new{i}" for i in range(50))], 0.1, "salt")
    assert val <= more  # adding episodes never moves an existing one between splits
    assert split_episodes(keys[:2], 0.01, "salt") and len(split_episodes(keys[:2], 0.01, "salt")) == 1


def test_split_keeps_episodes_whole(small_dataset: Path):
    bundle = open_datasets(_data(small_dataset, val_fraction=0.3), SPEC)
    assert bundle.val is not None
    assert not set(bundle.train.episodes) & set(bundle.val.episodes)
    assert len(bundle.train) + len(bundle.val) == bundle.report.kept


def test_mixing_weights(small_dataset: Path, other_dataset: Path):
    """Draw probabilities follow the per-path weights, whatever the dataset sizes."""
    bundle = open_datasets(_data(small_dataset, other_dataset, weights=(1.0, 3.0), val_fraction=0.0), SPEC)
    probs = bundle.probabilities
    first = np.array([r.source_index == 0 for r in bundle.train.refs])
    assert probs is not None and abs(probs[first].sum() - 0.25) < 1e-9
    sampler = MixtureSampler(len(bundle.train), probs, num_samples=4000, seed=0)
    drawn = np.array([first[i] for i, _ in sampler])
    assert abs(drawn.mean() - 0.25) < 0.03


def test_sampler_shards_ranks_and_skips():
    """Ranks get disjoint shares of one global order; skip resumes mid-epoch."""
    a = list(MixtureSampler(10, seed=3, rank=0, world_size=2))
    b = list(MixtureSampler(10, seed=3, rank=1, world_size=2))
    assert len(a) == len(b) == 5 and not {i for i, _ in a} & {i for i, _ in b}
    s = MixtureSampler(10, seed=3, rank=0, world_size=2)
    s.set_epoch(0, skip=2)
    assert list(s) == a[2:]
    s.set_epoch(1)
    assert list(s) != a


def test_instruction_is_drawn_at_random(small_dataset: Path):
    bundle = open_datasets(_data(small_dataset, val_fraction=0.0), SPEC)
    seen = {bundle.train[(0, seed)]["instruction"] for seed in range(30)}
    assert len(seen) == 3
    assert bundle.train[(0, 7)]["instruction"] == bundle.train[(0, 7)]["instruction"]


def test_hflip_mirrors_the_trace_consistently(small_dataset: Path):
    """After a flip, step 0 is still the canonical grid, moving points sit on the block in the flipped
    image, and 'left'/'right' are swapped in the instruction."""
    cfg = _data(small_dataset, val_fraction=0.0, augment=AugmentConfig(hflip_prob=1.0))
    plain = open_datasets(_data(small_dataset, val_fraction=0.0), SPEC).train
    flipped = open_datasets(cfg, SPEC).train
    a, b = plain[(0, 1)], flipped[(0, 1)]
    grid = torch.from_numpy(query_grid_fractions(32, 32, SPEC.grid_size)).float()
    assert torch.allclose(b["uvz"][:, 0, :2], grid, atol=1e-5)
    assert torch.equal(b["image"], a["image"].flip(-1))
    moving = (b["uvz"][:, -1, :2] - b["uvz"][:, 0, :2]).norm(dim=-1) > 0.05
    assert moving.any()
    px = (b["uvz"][moving, 0, :2] * 32).round().long().clamp(0, 31)
    colours = b["image"][:, px[:, 1], px[:, 0]].T
    assert (colours.max(dim=1).values - colours.min(dim=1).values > 0.3).all()  # saturated block colour
    du_plain = a["uvz"][:, -1, 0] - a["uvz"][:, 0, 0]
    du_flip = b["uvz"][:, -1, 0] - b["uvz"][:, 0, 0]
    assert torch.allclose(du_flip.sort().values, (-du_plain).sort().values, atol=1e-5)


def test_a_shift_moves_the_trace_with_the_image(small_dataset: Path):
    """With shifts on, step 0 is still the canonical grid and the moving points still start on the block
    of the shifted image; draws with shifts differ from the plain sample and repeat for a seed."""
    cfg = _data(small_dataset, val_fraction=0.0, augment=AugmentConfig(shift_cells=2))
    plain = open_datasets(_data(small_dataset, val_fraction=0.0), SPEC).train
    shifted = open_datasets(cfg, SPEC).train
    grid = torch.from_numpy(query_grid_fractions(32, 32, SPEC.grid_size)).float()
    moved = 0
    for seed in range(6):
        a, b = plain[(0, seed)], shifted[(0, seed)]
        assert torch.equal(b["image"], shifted[(0, seed)]["image"])
        assert torch.allclose(b["uvz"][:, 0, :2], grid, atol=1e-5)
        if torch.equal(a["image"], b["image"]):
            continue  # drew no shift
        moved += 1
        moving = ((b["uvz"][:, -1, :2] - b["uvz"][:, 0, :2]).norm(dim=-1) > 0.05) & b["visible"][:, 0]
        assert moving.any()
        px = (b["uvz"][moving, 0, :2] * 32).round().long().clamp(0, 31)
        colours = b["image"][:, px[:, 1], px[:, 0]].T
        assert (colours.max(dim=1).values - colours.min(dim=1).values > 0.3).all()  # saturated block colour
    assert moved >= 3


def test_swap_left_right():
    from tracegen.train.augment import swap_left_right

    assert swap_left_right("Push the Left cup to the right, leftmost first") == (
        "Push the Right cup to the left, rightmost first"
    )
    assert swap_left_right("bright light") == "bright light"


def test_color_jitter_changes_image_only(small_dataset: Path):
    cfg = _data(
        small_dataset, val_fraction=0.0, augment=AugmentConfig(brightness=0.5, contrast=0.5, saturation=0.5)
    )
    ds = open_datasets(cfg, SPEC).train
    plain = open_datasets(_data(small_dataset, val_fraction=0.0), SPEC).train
    a, b = plain[(0, 4)], ds[(0, 4)]
    assert not torch.allclose(a["image"], b["image"]) and torch.equal(a["uvz"], b["uvz"])


def _authors_episode(root: Path, name: str, moving: bool = True) -> None:
    from PIL import Image

    ep = root / name
    for sub in ("images", "samples", "depth"):
        (ep / sub).mkdir(parents=True)
    w, h = 40, 30
    Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(ep / "images" / f"{name}_0.png")
    g = SPEC.grid_size
    u, v = np.meshgrid(np.linspace(0, w - 1, g), np.linspace(0, h - 1, g))
    start = np.stack([u.ravel(), v.ravel(), np.full(g * g, 0.8)], -1)
    traj = np.full((g * g, 128, 3), -np.inf)
    for t in range(6):
        traj[:, t] = start + (np.array([2.0 * t, 0.0, 0.0]) if moving else 0.0)
    valid = np.zeros(128, bool)
    valid[:6] = True
    np.savez(
        ep / "samples" / f"{name}_0.npz",
        traj=traj,
        valid_steps=valid,
        keypoints=start[:, :2],
        frame_index=np.array([0]),
    )
    np.savez(ep / "depth" / f"{name}_0_raw.npz", depth=np.full((h, w), 0.8, np.float32))
    (ep / "three_instructions.json").write_text(
        json.dumps(
            {"instruction_1": "wipe the table", "instruction_2": "move the cloth", "instruction_3": "clean"}
        )
    )


def test_authors_layout(tmp_path: Path):
    """The authors' TraceForge output is read: pixels -> fractions, -inf padding -> repeated last step."""
    _authors_episode(tmp_path / "authors", "vid_a")
    _authors_episode(tmp_path / "authors", "vid_b", moving=False)
    bundle = open_datasets(_data(tmp_path / "authors", val_fraction=0.0), SPEC)
    assert bundle.report.kept == 1 and dict(bundle.report.rejected) == {"no_moving_point": 1}
    item = bundle.train[0]
    assert int(item["valid"].sum()) == 6 and bool(item["has_depth"])
    np.testing.assert_allclose(item["uvz"][-1, 5].numpy(), [(39 + 10) / 40, 29 / 30, 0.8], atol=1e-5)
    assert torch.equal(item["uvz"][:, 6:], item["uvz"][:, 5:6].expand(-1, SPEC.num_steps - 6, -1))
    assert item["instruction"] == "wipe the table" and abs(float(item["depth"].mean()) - 0.8) < 1e-6


def test_reads_the_forge_writer(tmp_path: Path):
    """Round trip with TraceForge's own writer (tracegen.forge.writer)."""
    import tracegen.forge.writer as writer_mod
    from tracegen.trace import Trace, TraceMeta

    writer = writer_mod.DatasetWriter(tmp_path / "forged", SPEC)
    g, w, h = SPEC.grid_size, 48, 36
    u, v = np.meshgrid(np.linspace(0, w - 1, g), np.linspace(0, h - 1, g))
    uv = np.stack([u.ravel(), v.ravel()], -1)[:, None, :] + np.arange(SPEC.num_steps)[None, :, None] * [
        1.5,
        0.5,
    ]
    depth_tracks = np.full(uv.shape[:2], 0.9)
    meta = TraceMeta(
        image_size=(w, h), K=np.array([[50.0, 0, 23.5], [0, 50.0, 17.5], [0, 0, 1]]), episode="e0"
    )
    trace = Trace.from_pixels(uv, depth_tracks, meta)
    rgb = np.full((h, w, 3), 90, np.uint8)
    row = writer_mod.make_row(
        trace, rgb, np.full((h, w), 0.9, np.float32), ["lift it"], "e0", "test", "human"
    )
    writer.add("e0", [row])
    writer.close()
    bundle = open_datasets(_data(tmp_path / "forged", val_fraction=0.0), SPEC)
    item = bundle.train[0]
    np.testing.assert_allclose(item["uvz"].numpy(), trace.uvz, atol=1e-6)
    assert abs(float(item["depth"].max()) - 0.9) < 1e-3 and item["instruction"] == "lift it"
    assert torch.equal(item["visible"], torch.from_numpy(trace.visible))


def test_motion_in_depth_alone_keeps_a_sample():
    """A point that only moves towards the camera (0.3 m at 1 m) is motion; 2D-only zeros are not."""
    from tracegen.train.config import FilterConfig
    from tracegen.train.sources import filter_reason

    uvz = np.zeros((4, 6, 3))
    uvz[..., :2] = 0.5
    uvz[..., 2] = 1.0
    uvz[0, :, 2] = np.linspace(1.0, 0.7, 6)
    filt = FilterConfig(min_point_motion=0.1)
    assert filter_reason(uvz, 6, filt) is None
    flat = uvz.copy()
    flat[..., 2] = 0.0  # no depth: nothing moves
    assert filter_reason(flat, 6, filt) == "no_moving_point"


def test_end_effector_track_is_read_padded_and_mirrored(tmp_path: Path):
    """A row whose meta_json carries extra.ee_uvz gives ``ee_uvz`` (held after the last valid step) and
    ``has_ee``; a horizontal flip mirrors its u like the image's; rows without it give zeros and False."""
    rows = _rows(2)
    meta = json.loads(rows[0]["meta_json"])
    num_valid = int(np.sum(rows[0]["valid"]))
    ee = np.stack(
        [np.linspace(0.2, 0.6, SPEC.num_steps), np.full(SPEC.num_steps, 0.5), np.full(SPEC.num_steps, 0.9)], 1
    )
    meta.setdefault("extra", {})["ee_uvz"] = ee.tolist()
    rows[0]["meta_json"] = json.dumps(meta)
    root = write_forged(tmp_path / "ee", rows, SPEC)
    by_id = {}
    for flip in (0.0, 1.0):
        ds = open_datasets(_data(root, val_fraction=0.0, augment=AugmentConfig(hflip_prob=flip)), SPEC).train
        by_id[flip] = {ds[(i, 1)]["sample_id"]: ds[(i, 1)] for i in range(len(ds))}
    plain, flipped = by_id[0.0][rows[0]["sample_id"]], by_id[1.0][rows[0]["sample_id"]]
    expected = ee.copy()
    expected[num_valid:] = ee[num_valid - 1]
    assert bool(plain["has_ee"]) and plain["ee_uvz"].shape == (SPEC.num_steps, 3)
    np.testing.assert_allclose(plain["ee_uvz"].numpy(), expected, atol=1e-6)
    np.testing.assert_allclose(flipped["ee_uvz"][:, 0].numpy(), 31.0 / 32.0 - expected[:, 0], atol=1e-6)
    other = by_id[0.0][rows[1]["sample_id"]]
    assert not bool(other["has_ee"]) and float(other["ee_uvz"].abs().sum()) == 0.0


def test_the_same_samples_written_in_another_row_order_train_in_the_same_order(tmp_path):
    """A forge writes rows in the order its workers finish; the training refs (and so the batches a seed
    draws) must not depend on it."""
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=2)
    rng = np.random.default_rng(0)
    rows = [row for e in range(6) for row in make_episode(cfg, SPEC, rng, f"ep{e:05d}")]
    forward = write_forged(tmp_path / "forward", rows, SPEC)
    backward = write_forged(tmp_path / "backward", rows[::-1], SPEC)
    ids = []
    for root in (forward, backward):
        bundle = open_datasets(DataConfig(paths=(str(root),), image_size=32, val_fraction=0.0), SPEC)
        ids.append([bundle.train[i]["sample_id"] for i in range(len(bundle.train))])
    assert len(ids[0]) == len(rows)
    assert ids[0] == ids[1]
