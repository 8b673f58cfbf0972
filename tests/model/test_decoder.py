"""Trace <-> video packing, the diffusers CogVideoX decoder wrapper, and the paper's parameter counts."""

from __future__ import annotations

import pytest
import torch

from tracegen.model import load_config
from tracegen.model.config import DecoderConfig
from tracegen.model.decoder import TraceDecoder, pack, unpack
from tracegen.model.encoders import count_parameters
from tracegen.trace import TraceSpec


@pytest.mark.parametrize("steps_per_frame", [1, 2, 8])
def test_pack_layout_and_round_trip(steps_per_frame):
    g, length = 4, 8
    steps = torch.randn(2, g * g, length, 3)
    video = pack(steps, g, steps_per_frame)
    assert video.shape == (2, length // steps_per_frame, 3 * steps_per_frame, g, g)
    # element (row, col) of frame f, channel 3 j + a is point n = g row + col at step f s + j, axis a
    b, row, col, f, j, a = 1, 2, 3, length // steps_per_frame - 1, steps_per_frame - 1, 2
    assert video[b, f, 3 * j + a, row, col] == steps[b, g * row + col, f * steps_per_frame + j, a]
    assert torch.equal(unpack(video, steps_per_frame), steps)


def _decoder(mask_text_padding=True, num_cond=6):
    torch.manual_seed(0)
    cfg = DecoderConfig(
        num_layers=1,
        num_heads=2,
        head_dim=16,
        time_embed_dim=32,
        steps_per_frame=2,
        patch_size=2,
        mask_text_padding=mask_text_padding,
    )
    return TraceDecoder(cfg, TraceSpec(grid_size=4, horizon=4), cond_width=8, num_cond_tokens=num_cond).eval()


def test_decoder_shapes_and_time_dependence():
    dec = _decoder()
    x, cond = torch.randn(2, 2, 6, 4, 4), torch.randn(2, 6, 8)
    v = dec(x, torch.tensor([0.2, 0.2]), cond)
    assert v.shape == x.shape and v.dtype == torch.float32
    assert dec.num_trace_tokens == 2 * 2 * 2
    assert not torch.allclose(v, dec(x, torch.tensor([0.9, 0.9]), cond))


def test_padding_tokens_are_masked_out_of_the_joint_attention():
    dec = _decoder()
    x, cond = torch.randn(1, 2, 6, 4, 4), torch.randn(1, 6, 8)
    mask = torch.tensor([[True, True, True, True, False, False]])
    other = cond.clone()
    other[:, 4:] = torch.randn(1, 2, 8) * 10
    t = torch.tensor([0.5])
    assert torch.allclose(dec(x, t, cond, mask), dec(x, t, other, mask), atol=1e-5)
    assert not torch.allclose(dec(x, t, cond), dec(x, t, other), atol=1e-3)  # unmasked: they matter
    unmasked = _decoder(mask_text_padding=False)
    assert not torch.allclose(unmasked(x, t, cond, mask), unmasked(x, t, other, mask), atol=1e-3)


@pytest.mark.parametrize(("preset", "millions"), [("paper-original", 72.97), ("paper-large", 229.48)])
def test_paper_decoder_matches_the_official_parameter_count(preset, millions):
    cfg = load_config(preset)
    local = cfg.decoder.local_condition_dim
    # the local condition only widens the patch embedding's input: local x p x p x width more weights
    extra = local * cfg.decoder.patch_size**2 * cfg.decoder.width
    with torch.device("meta"):
        dec = TraceDecoder(cfg.decoder, cfg.trace, cfg.fusion.width, num_cond_tokens=576 + 128)
    assert (count_parameters(dec)[0] - extra) / 1e6 == pytest.approx(millions, abs=0.01)
    assert dec.num_trace_tokens == 1600 and dec.channels == 6 and dec.num_frames == 16


def test_paper_differs_from_the_authors_decoder_only_by_the_local_condition():
    paper, original = load_config("paper"), load_config("paper-original")
    with torch.device("meta"):
        a = TraceDecoder(paper.decoder, paper.trace, 768, num_cond_tokens=704)
        b = TraceDecoder(original.decoder, original.trace, 768, num_cond_tokens=704)
    extra = paper.decoder.local_condition_dim * 2 * 2 * 768
    assert count_parameters(a)[0] - count_parameters(b)[0] == extra


def test_tiny_decoder_uses_400_trace_tokens():
    cfg = load_config("tiny")
    assert cfg.num_trace_tokens == 400
    assert cfg.decoder.width == 256
