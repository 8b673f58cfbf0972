"""The TraceGen model: shapes, masked loss, CFG training, depth-mask token, sampling, checkpoints, errors."""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest
import torch

from tracegen.errors import BackendUnavailableError, ConfigError, InputError
from tracegen.model import TraceGen
from tracegen.trace import Trace


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def _clone(batch):
    return {k: (v.clone() if isinstance(v, torch.Tensor) else list(v)) for k, v in batch.items()}


# ------------------------------------------------------------------ shapes


def test_shapes_and_dtypes_through_every_part(small_model, batch):
    m, cfg = small_model, small_model.config
    b, n, s = 3, cfg.trace.num_points, cfg.trace.num_steps
    frozen = m.encode_frozen(batch)
    assert set(frozen) == {"text", "text_mask"}  # conv encoders train from scratch: nothing else to cache
    assert frozen["text"].shape == (b, 8, 32) and frozen["text"].dtype == torch.float32
    assert frozen["text_mask"].dtype == torch.bool and not frozen["text"].requires_grad
    cond, mask = m.condition(batch)
    assert cond.shape == (b, m.num_cond_tokens, cfg.fusion.width) and mask.shape == (b, m.num_cond_tokens)
    assert m.num_cond_tokens == 4 * 4 + 8
    x0, lmask = m.targets(batch)
    assert x0.shape == lmask.shape == (b, n, s - 1, 3)
    out = m.loss(batch)
    assert out["loss"].dim() == 0 and out["loss"].requires_grad
    assert {"loss_uv", "loss_z", "t_mean", "valid_fraction", "cond_dropped"} <= set(out)
    uvz = m.sample(batch, num_samples=2, steps=2, seed=0)
    assert uvz.shape == (b, 2, n, s, 3) and uvz.dtype == torch.float32


def test_frozen_features_replace_recomputation(small_model, batch):
    m = small_model.eval()
    frozen = m.encode_frozen(batch)
    a = m.loss(batch, generator=_gen())["loss"]
    b = m.loss(batch, frozen=frozen, generator=_gen())["loss"]
    assert torch.allclose(a, b)
    fake = {k: (torch.randn_like(v) if v.is_floating_point() else v) for k, v in frozen.items()}
    # it is really used: the condition tokens follow the handed-in features
    assert not torch.allclose(m.conditions(batch, frozen)[0], m.conditions(batch, frozen=fake)[0])
    with pytest.raises(InputError, match="frozen"):
        m.loss(batch, frozen={"text": frozen["text"][:, :3], "text_mask": frozen["text_mask"]})


def test_trainable_parameters_exclude_frozen_text_backbone(small_model):
    names = {n for n, _ in small_model.named_trainable_parameters()}
    assert not any(n.startswith("text.backbone.") for n in names)
    assert "null_condition" in names and "depth_mask_token" in names
    assert any(n.startswith("streams.rgb_primary.backbone.") for n in names)
    assert len(small_model.trainable_parameters()) == len(names)


# ------------------------------------------------------------------ loss masking


def test_loss_ignores_padded_steps_and_z_without_depth(small_model, batch):
    m = small_model.eval()
    base = m.loss(batch, generator=_gen())["loss"]
    changed = _clone(batch)
    last = int(changed["valid"][0].sum())
    assert last < changed["valid"].shape[1]  # sample 0 has padded steps
    changed["uvz"][0, :, last:] = torch.randn_like(changed["uvz"][0, :, last:]) * 5
    changed["uvz"][0, :, last + 1 :, 0] = float("nan")
    changed["has_depth"][1] = False
    changed["uvz"][1, :, 1:, 2] += torch.rand(changed["uvz"].shape[1], changed["uvz"].shape[2] - 1)
    masked_out = m.loss(changed, generator=_gen())
    # the depth of sample 1 now goes through the mask token, so compare against the same has_depth
    ref = _clone(batch)
    ref["has_depth"][1] = False
    assert torch.allclose(masked_out["loss"], m.loss(ref, generator=_gen())["loss"])
    valid_change = _clone(batch)
    valid_change["uvz"][0, :, 1, 0] += 0.01
    assert not torch.allclose(base, m.loss(valid_change, generator=_gen())["loss"])


def test_loss_mask_counts(small_model, make_small_config, batch):
    b = _clone(batch)
    b["has_depth"][2] = False
    n, horizon = small_model.config.trace.num_points, small_model.config.trace.horizon
    # the preset (hold_end): every step after a window's end counts, as "stay at the last valid position"
    _, mask = small_model.targets(b)
    assert mask[0].sum() == horizon * n * 3 and mask[2].sum() == horizon * n * 2
    assert not mask[2, ..., 2].any()
    # the paper: padded steps are out of the loss
    cfg = make_small_config()
    paper = TraceGen(dataclasses.replace(cfg, flow=dataclasses.replace(cfg.flow, hold_end=False)))
    _, mask = paper.targets(b)
    steps = (b["valid"][:, 1:] & b["valid"][:, :-1]).sum(1)
    assert steps[0] < horizon
    assert mask[0].sum() == steps[0] * n * 3 and mask[2].sum() == steps[2] * n * 2
    assert not mask[2, ..., 2].any()


def test_loss_rejects_nan_inside_valid_steps(small_model, batch):
    bad = _clone(batch)
    bad["uvz"][0, 0, 1, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        small_model.loss(bad)


# ------------------------------------------------------------------ CFG and depth mask


def test_condition_dropout_uses_the_learned_null_condition(make_small_config, batch):
    import dataclasses

    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, flow=dataclasses.replace(cfg.flow, cond_drop_prob=0.999999))
    torch.manual_seed(0)
    m = TraceGen(cfg).train()
    other = _clone(batch)
    other["image"] = 1.0 - other["image"]
    other["instruction"] = ["open the drawer"] * 3
    a = m.loss(batch, generator=_gen())
    assert a["cond_dropped"].item() == 1.0
    assert torch.allclose(a["loss"], m.loss(other, generator=_gen())["loss"])  # the condition is gone
    a["loss"].backward()
    assert m.null_condition.grad is not None and m.null_condition.grad.abs().sum() > 0
    assert m.fusion.visual_proj.weight.grad is None or m.fusion.visual_proj.weight.grad.abs().sum() == 0
    m.eval()  # no dropout outside training
    e = m.loss(batch, generator=_gen())
    assert e["cond_dropped"].item() == 0.0
    assert not torch.allclose(e["loss"], m.loss(other, generator=_gen())["loss"])


def test_text_dropout_replaces_only_text_tokens(small_model, batch):
    m = small_model
    cond, mask = m.condition(batch)
    import dataclasses

    m_cfg = m.config
    object.__setattr__(
        m,
        "config",
        dataclasses.replace(
            m_cfg, flow=dataclasses.replace(m_cfg.flow, cond_drop_prob=0.0, text_drop_prob=0.999999)
        ),
    )
    try:
        dropped, dmask, all_dropped = m.drop_condition(cond, mask, _gen())
    finally:
        object.__setattr__(m, "config", m_cfg)
    v = m.num_visual_tokens
    assert not all_dropped.any()
    assert torch.equal(dropped[:, :v], cond[:, :v])
    assert torch.allclose(dropped[:, v:], m.null_condition[v:].expand(3, -1, -1))
    assert dmask.all()


def test_depth_mask_token_replaces_depth_when_missing(small_model, batch):
    m = small_model
    no_depth = _clone(batch)
    no_depth["has_depth"][:] = False
    changed = _clone(no_depth)
    changed["depth"] = changed["depth"] * 3.0
    a, _ = m.condition(no_depth)
    assert torch.allclose(a, m.condition(changed)[0])  # depth is ignored without has_depth
    with_depth = _clone(batch)
    changed_d = _clone(batch)
    changed_d["depth"] = changed_d["depth"] * 3.0
    assert not torch.allclose(m.condition(with_depth)[0], m.condition(changed_d)[0])
    out = m.loss(no_depth)
    out["loss"].backward()
    assert m.depth_mask_token.grad is not None and m.depth_mask_token.grad.abs().sum() > 0
    m.zero_grad()


# ------------------------------------------------------------------ sampling


def test_sampling_is_seeded_batched_and_starts_at_grid_and_depth(small_model, batch):
    m = small_model
    a = m.sample(batch, num_samples=3, steps=2, seed=7)
    assert torch.equal(a, m.sample(batch, num_samples=3, steps=2, seed=7))
    assert not torch.allclose(a, m.sample(batch, num_samples=3, steps=2, seed=8))
    assert not torch.allclose(a[:, 0], a[:, 1])  # the K samples are different draws
    g = m.config.trace.grid_size
    h, w = batch["image"].shape[-2:]
    u = torch.linspace(0, w - 1, g) / w
    v = torch.linspace(0, h - 1, g) / h
    assert torch.allclose(a[0, 0, :g, 0, 0], u) and torch.allclose(a[0, 0, ::g, 0, 1], v)
    assert torch.allclose(a[..., 0, 2], batch["uvz"][:, None, :, 0, 2].expand_as(a[..., 0, 2]))
    inc = a[..., 1:, :] - a[..., :-1, :]
    scale = torch.tensor(m.config.trace.increment_scale)
    assert (inc.abs() <= scale * 20).all() and inc.abs().sum() > 0


def test_sampling_without_depth_gives_z_zero(small_model, batch):
    b = _clone(batch)
    b["has_depth"][1] = False
    out = small_model.sample(b, steps=1, seed=0)
    assert (out[1, ..., 2] == 0).all() and (out[0, ..., 2] > 0).all()


def test_heun_two_steps_differs_from_euler_two_steps(make_small_config, batch):
    cfg = make_small_config()
    # the generative schedule: tiny's time shift 1000 puts both solvers' steps at the noise end
    torch.manual_seed(0)
    m = TraceGen(dataclasses.replace(cfg, flow=dataclasses.replace(cfg.flow, time_shift=1.0))).eval()
    e = m.sample(batch, steps=2, solver="euler", seed=0)
    h = m.sample(batch, steps=2, solver="heun", seed=0)
    assert not torch.allclose(e, h, atol=1e-4)


def test_guidance_zero_is_the_unconditional_model(small_model, batch):
    other = _clone(batch)
    other["image"] = 1.0 - other["image"]
    other["instruction"] = ["open the drawer"] * 3
    m = small_model
    u1 = m.sample(batch, steps=2, guidance_scale=0.0, seed=3)
    u2 = m.sample(other, steps=2, guidance_scale=0.0, seed=3)
    assert torch.allclose(u1, u2, atol=1e-5)  # only the null branch is left
    assert not torch.allclose(m.sample(batch, steps=2, seed=3), m.sample(other, steps=2, seed=3), atol=1e-5)


def test_guidance_is_the_linear_cfg_combination(small_model, batch):
    # one Euler step: x0 = x1 - (v_null + s (v_cond - v_null)) is linear in s
    m = small_model
    out = {s: m.sample(batch, steps=1, solver="euler", guidance_scale=s, seed=5) for s in (0.0, 1.0, 3.0)}
    assert not torch.allclose(out[1.0], out[3.0], atol=1e-5)
    assert torch.allclose(out[3.0] - out[1.0], 2 * (out[1.0] - out[0.0]), atol=1e-4)


def test_predict_returns_traces(small_model):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (30, 40, 3), dtype=np.uint8)
    depth = np.full((30, 40), 1.5, np.float32)
    depth[0, 0] = np.nan  # NaN = missing in the user-facing API
    k = np.array([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]])
    traces = small_model.predict(rgb, depth, "pick up the cup", K=k, num_samples=2, steps=2, seed=0)
    assert len(traces) == 2 and all(isinstance(t, Trace) for t in traces)
    t0 = traces[0]
    assert t0.has_depth and t0.meta.image_size == (40, 30) and np.allclose(t0.meta.K, k)
    assert t0.uvz.shape == (100, 33, 3) and np.allclose(t0.uvz[1:, 0, 2], 1.5)
    flat = small_model.predict(rgb, None, "pick up the cup", steps=1, seed=0)[0]
    assert not flat.has_depth and (flat.uvz[..., 2] == 0).all()


# ------------------------------------------------------------------ checkpoints


def test_save_load_round_trip_gives_identical_samples(small_model, batch, tmp_path):
    path = small_model.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in path.iterdir()) == ["README.md", "config.json", "model.safetensors"]
    from safetensors import safe_open

    with safe_open(str(path / "model.safetensors"), "pt") as f:
        keys = list(f.keys())
    assert not any(k.startswith("text.backbone.") for k in keys)  # frozen encoder referenced, not copied
    assert any(k.startswith("decoder.") for k in keys)
    data = json.loads((path / "config.json").read_text())
    assert data["trace"]["increment_scale"] == [0.05, 0.05, 0.04] and data["rgb_primary"]["image_size"] == 32
    loaded = TraceGen.from_pretrained(path)
    assert loaded.config == small_model.config
    a = small_model.sample(batch, num_samples=2, steps=3, solver="heun", guidance_scale=1.5, seed=11)
    assert torch.equal(
        a, loaded.sample(batch, num_samples=2, steps=3, solver="heun", guidance_scale=1.5, seed=11)
    )


def test_mismatched_or_pickled_checkpoints_are_refused(small_model, tmp_path):
    path = small_model.save_pretrained(tmp_path / "ckpt")
    data = json.loads((path / "config.json").read_text())
    data["decoder"]["num_layers"] = 2
    (path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="does not match"):
        TraceGen.from_pretrained(path)
    path2 = small_model.save_pretrained(tmp_path / "ckpt2")
    with pytest.raises(ConfigError, match="do not match"):
        TraceGen.from_pretrained(path2, overrides=["decoder.num_layers=2"])
    data = json.loads((path2 / "config.json").read_text())
    data["decoder"]["bogus"] = 1
    (path2 / "config.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="bogus"):
        TraceGen.from_pretrained(path2)
    pickled = tmp_path / "pickled"
    pickled.mkdir()
    torch.save({"x": torch.zeros(1)}, pickled / "pytorch_model.bin")
    (pickled / "config.json").write_text("{}")
    with pytest.raises(InputError, match="pickle"):
        TraceGen.from_pretrained(pickled)
    with pytest.raises(InputError, match="not found"):
        TraceGen.from_pretrained(tmp_path / "nothing")


def test_missing_pretrained_encoder_gives_clear_error(make_small_config):
    import dataclasses

    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, text=dataclasses.replace(cfg.text, source="/nonexistent/t5-base"))
    with pytest.raises(BackendUnavailableError, match="t5-base"):
        TraceGen(cfg)


# ------------------------------------------------------------------ bad inputs


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda b: b.update(image=b["image"][:, :2]), "image"),
        (lambda b: b.update(image=b["image"][:, :, :4, :4]), "image"),
        (lambda b: b.update(image=b["image"] * 255), r"\[0, 1\]"),
        (lambda b: b.update(depth=b["depth"][..., :-1]), "depth"),
        (lambda b: b["depth"].__setitem__((0, 0, 0, 0), float("nan")), "NaN"),
        (lambda b: b["depth"].__setitem__((0, 0, 0, 0), -1.0), "negative"),
        (lambda b: b.update(instruction=["", "a", "b"]), "empty"),
        (lambda b: b.update(instruction=["a"]), "instruction"),
        (lambda b: b.update(has_depth=b["has_depth"].float()), "has_depth"),
        (lambda b: b.update(uvz=b["uvz"][:, :10]), "uvz"),
        (lambda b: b.update(valid=b["valid"][:, :5]), "valid"),
        (lambda b: b.pop("visible"), "visible"),
    ],
)
def test_bad_inputs_raise_clear_errors(small_model, batch, edit, match):
    bad = _clone(batch)
    edit(bad)
    with pytest.raises(InputError, match=match):
        small_model.loss(bad)


def test_bad_predict_inputs(small_model):
    rgb = np.zeros((20, 20, 3), np.uint8)
    with pytest.raises(InputError, match="rgb"):
        small_model.predict(rgb[..., :2], None, "x")
    with pytest.raises(InputError, match="depth"):
        small_model.predict(rgb, np.ones((10, 10)), "x")
    with pytest.raises(InputError, match="no valid pixel"):
        small_model.predict(rgb, np.full((20, 20), np.nan), "x")
    with pytest.raises(InputError, match="empty"):
        small_model.predict(rgb, None, "  ")


def test_model_copy_is_independent(small_model):
    clone = copy.deepcopy(small_model)
    with torch.no_grad():
        clone.null_condition.add_(1.0)
    assert not torch.allclose(clone.null_condition, small_model.null_condition)


def test_encoders_run_once_and_cfg_branches_share_one_decoder_call(small_model, batch):
    m = small_model
    calls = {"encoder": 0, "text": 0, "decoder": []}
    hooks = [
        m.streams["rgb_primary"].backbone.register_forward_hook(
            lambda *a: calls.__setitem__("encoder", calls["encoder"] + 1)
        ),
        m.text.backbone.register_forward_hook(lambda *a: calls.__setitem__("text", calls["text"] + 1)),
        m.decoder.register_forward_hook(lambda mod, args, out: calls["decoder"].append(args[0].shape[0])),
    ]
    try:
        m.sample(batch, num_samples=2, steps=3, solver="heun", guidance_scale=2.0, seed=0)
    finally:
        for h in hooks:
            h.remove()
    assert calls["encoder"] == 1 and calls["text"] == 1
    # 3 Heun steps x 2 evaluations, cond + null batched together; a clean-sample network's last step is Euler
    assert calls["decoder"] == [2 * 3 * 2] * 5


def test_mask_invisible_drops_occluded_points_from_the_loss(make_small_config, batch):
    import dataclasses

    cfg = make_small_config()
    torch.manual_seed(0)
    plain = TraceGen(cfg).eval()
    masked = TraceGen(
        dataclasses.replace(cfg, flow=dataclasses.replace(cfg.flow, mask_invisible=True))
    ).eval()
    masked.load_state_dict(plain.state_dict())
    occluded = _clone(batch)
    occluded["visible"][:, 5, 3:] = False
    moved = _clone(occluded)
    moved["uvz"][:, 5, 4:, :2] += 0.2  # the occluded point's (unreliable) track changes
    same = masked.loss(occluded, generator=_gen())["loss"], masked.loss(moved, generator=_gen())["loss"]
    assert torch.allclose(*same)
    assert not torch.allclose(
        plain.loss(occluded, generator=_gen())["loss"], plain.loss(moved, generator=_gen())["loss"]
    )


def test_local_condition_follows_the_image_under_each_query_point(make_small_config, batch):
    """With decoder.local_condition_dim, a change of the image under one query point changes that
    point's local condition more than the local condition of the farthest point."""
    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, decoder=dataclasses.replace(cfg.decoder, local_condition_dim=8))
    torch.manual_seed(0)
    m = TraceGen(cfg).eval()
    b = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    local = m.conditions(b).local
    assert local.shape == (3, cfg.trace.num_points, 8)
    changed = {**b, "image": b["image"].clone()}
    changed["image"][:, :, :4, :4] = 0.0  # under grid point 0 (top left); the background is grey
    local2 = m.conditions(changed).local
    delta = (local2 - local).abs().mean(dim=(0, 2))
    assert delta[0] > 5 * delta[-1]  # point 0 vs the bottom-right point


def test_displacement_targets_with_local_condition_train_and_sample(make_small_config, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(
        cfg,
        decoder=dataclasses.replace(cfg.decoder, local_condition_dim=8, steps_per_frame=8, patch_size=1),
        flow=dataclasses.replace(cfg.flow, target="displacement", moving_weight=3.0),
    )
    torch.manual_seed(0)
    m = TraceGen(cfg).train()
    out = m.loss(batch)
    out["loss"].backward()
    assert torch.isfinite(out["loss"])
    assert m.local_proj[0].weight.grad.abs().sum() > 0  # the local condition is trained
    m.eval()
    uvz = m.sample(batch, num_samples=2, steps=2, guidance_scale=2.0, seed=0)
    assert uvz.shape == (3, 2, cfg.trace.num_points, cfg.trace.num_steps, 3)
    torch.testing.assert_close(
        uvz[:, :, :, 0, :2], m.start_points(batch)[:, None, :, :2].expand(-1, 2, -1, -1)
    )


def test_sample_prediction_trains_on_x0_and_an_oracle_network_samples_the_ground_truth(
    make_small_config, batch
):
    from tracegen.model.decoder import pack

    cfg = make_small_config()
    cfg = dataclasses.replace(
        cfg,
        decoder=dataclasses.replace(cfg.decoder, steps_per_frame=8, patch_size=1),
        flow=dataclasses.replace(cfg.flow, target="displacement", prediction="sample"),
        trace=dataclasses.replace(cfg.trace, increment_clip=1e3),  # no clipping: exact round trip
    )
    torch.manual_seed(0)
    m = TraceGen(cfg).eval()
    full = dict(batch, has_depth=torch.ones_like(batch["has_depth"]), valid=torch.ones_like(batch["valid"]))
    x0, _ = m.targets(full)
    packed = pack(x0, cfg.trace.grid_size, m.decoder.steps_per_frame)
    m.decoder.forward = lambda x, t, *a, **k: packed[: x.shape[0]]  # predicts the clean target exactly
    assert m.loss(full)["loss"].item() == pytest.approx(0.0, abs=1e-10)
    for solver in ("euler", "heun"):
        uvz = m.sample(full, steps=4, solver=solver, seed=0)[:, 0]
        expected = full["uvz"].float()
        torch.testing.assert_close(uvz[..., :2], expected[..., :2], atol=1e-5, rtol=0)


def test_checkpoints_written_before_a_config_field_existed_still_load(small_model, tmp_path):
    from safetensors.torch import load_file, save_file

    from tracegen.model.tracegen import config_digest

    path = small_model.save_pretrained(tmp_path / "old")
    data = json.loads((path / "config.json").read_text())
    del data["flow"]["prediction"], data["flow"]["min_sample_time"]  # as an older version wrote it
    (path / "config.json").write_text(json.dumps(data))
    stored = {k: v for k, v in data.items() if not k.startswith("_")}
    weights = load_file(str(path / "model.safetensors"))
    save_file(
        weights, str(path / "model.safetensors"), metadata={"tracegen_config_sha256": config_digest(stored)}
    )
    loaded = TraceGen.from_pretrained(path)
    assert loaded.config.flow.prediction == "velocity"  # the default the old model was trained with
